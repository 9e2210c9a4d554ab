"""What a classifier sees: a representation's columns less the ablated modules (`--without`), plus temporal
context from the previous frames of the same video (`--context K`); and mirrored copies for training
(`--augment mirror`).

Context follows links that `link_videos` sets between the frames of each video, so it never crosses videos and
only looks back: a frame's inputs depend on it and the frames before it, as they would on a live camera.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from handover_cli.errors import InputError
from handover_cli.learning.detections import MIRRORED_KEYPOINTS
from handover_cli.learning.features import ANGLE_SENTINEL, feature_matrix, feature_module, get_representation
from handover_cli.schemas import FrameRecord, TrainConfig


def link_videos(records: Iterable[FrameRecord]) -> None:
    """Point each record at the previous frame of its video among `records` (by frame index)."""
    last: dict[str, FrameRecord] = {}
    for record in sorted(records, key=lambda r: (r.video_name, r.frame)):
        record.previous = last.get(record.video_name)
        last[record.video_name] = record


def lookback(record: FrameRecord, window: int) -> list[FrameRecord]:
    """`record` and up to window - 1 frames before it in its video (following `link_videos`), nearest first."""
    chain = [record]
    while len(chain) < window and chain[-1].previous is not None:
        chain.append(chain[-1].previous)
    return chain


def kept_columns(names: Sequence[str], without: Sequence[str]) -> list[int]:
    return [index for index, name in enumerate(names) if feature_module(name) not in without]


def input_names(config: TrainConfig, names: Sequence[str]) -> list[str]:
    kept = [names[index] for index in kept_columns(names, config.without)]
    if not config.context:
        return kept
    return kept + [f"{name}_mean{config.context}" for name in kept] + [f"{name}_delta{config.context}" for name in kept]


def check_input_names(config: TrainConfig, names: Sequence[str]) -> list[str]:
    """`names` (a checkpoint's) are the inputs `config` makes; else ValueError (a damaged checkpoint)."""
    try:
        representation = get_representation(config.representation)
    except InputError as err:
        raise ValueError(f"config.representation: {err}") from err
    expected = input_names(config, representation.names)
    if list(names) != expected:
        raise ValueError(
            f"feature_names are not the {len(expected)} features of representation {config.representation!r}"
        )
    return expected


def classifier_inputs(records: Sequence[FrameRecord], config: TrainConfig) -> tuple[np.ndarray, list[str]]:
    """float32 [n, d] inputs of `records` under `config` (representation, without, context), and their names."""
    x, names = feature_matrix(records, config.representation)
    columns = kept_columns(names, config.without)
    x = x[:, columns]
    if config.context:
        means = _context_means(records, x, config)
        x = np.concatenate([x, means, np.where(x == ANGLE_SENTINEL, 0.0, x - means)], axis=1).astype(np.float32)
    return x, input_names(config, names)


def _context_means(records: Sequence[FrameRecord], x: np.ndarray, config: TrainConfig) -> np.ndarray:
    """Per column, the mean over the frame and its `context` previous frames, sentinels (missing) left out; the
    sentinel where all of them are missing."""
    row_of = {id(record): index for index, record in enumerate(records)}
    windows, earlier = [], []
    for record in records:
        window = lookback(record, config.context + 1)
        for previous in window[1:]:
            if id(previous) not in row_of:
                row_of[id(previous)] = len(records) + len(earlier)
                earlier.append(previous)
        windows.append([row_of[id(r)] for r in window])
    if earlier:
        more, names = feature_matrix(earlier, config.representation)
        x = np.concatenate([x, more[:, kept_columns(names, config.without)]])
    means = np.empty((len(records), x.shape[1]), dtype=np.float32)
    for index, rows in enumerate(windows):
        block = x[rows]
        present = block != ANGLE_SENTINEL
        counts = present.sum(axis=0)
        sums = np.where(present, block, 0.0).sum(axis=0)
        means[index] = np.where(counts > 0, sums / np.maximum(counts, 1), ANGLE_SENTINEL)
    return means


def mirrored(records: Sequence[FrameRecord]) -> list[FrameRecord]:
    """Mirror images of `records` (the other hand, the mirrored room), linked to mirrored previous frames."""
    memo: dict[int, FrameRecord] = {}
    return [mirror_record(record, memo) for record in records]


def mirror_record(record: FrameRecord, memo: dict[int, FrameRecord] | None = None) -> FrameRecord:
    """x -> width - x (x -> -x where the frame's width is unknown), left and right keypoints swapped, yaw and
    roll negated. Pixel representations see a mirrored room; `invariant` gives the same features."""
    memo = {} if memo is None else memo
    if id(record) in memo:
        return memo[id(record)]
    width = float(record.width or 0)

    def box(b: list[float]) -> list[float]:
        return [width - b[2], b[1], width - b[0], b[3]]

    def hand_points(person: list[list[float]]) -> list[list[float]]:
        return [[width - x, y, score] for x, y, score in person[4:] + person[:4]]  # the other hand's first

    objects, people, heads = record.object_detection, record.keypoint_detection, record.head_pose_estimation
    copy = record.model_copy(
        update={
            "object_detection": objects.model_copy(update={"pred_boxes": [box(b) for b in objects.pred_boxes]}),
            "keypoint_detection": people.model_copy(
                update={
                    "pred_boxes": [box(b) for b in people.pred_boxes],
                    "pred_keypoints": [
                        [[width - person[i][0], person[i][1], person[i][2]] for i in MIRRORED_KEYPOINTS]
                        for person in people.pred_keypoints
                    ],
                    "world_keypoints": [  # hip-centred: the mirror is x -> -x
                        [[-person[i][0], person[i][1], person[i][2]] for i in MIRRORED_KEYPOINTS]
                        for person in people.world_keypoints
                    ],
                    "hand_points": [hand_points(person) for person in people.hand_points],
                    "hands": [
                        hand.model_copy(
                            update={
                                "side": "left" if hand.side == "right" else "right",
                                "landmarks": [[width - x, y, z] for x, y, z in hand.landmarks],
                            }
                        )
                        for hand in people.hands
                    ],
                }
            ),
            "head_pose_estimation": heads.model_copy(
                update={
                    "predictions": [
                        pose.model_copy(update={"yaw": -pose.yaw, "roll": -pose.roll, "box": box(pose.box)})
                        for pose in heads.predictions
                    ]
                }
            ),
        }
    )
    memo[id(record)] = copy
    copy.previous = None if record.previous is None else mirror_record(record.previous, memo)
    return copy


def training_records(records: Sequence[FrameRecord], config: TrainConfig) -> list[FrameRecord]:
    """The records to fit on: `records`, and their mirror images under `--augment mirror`."""
    return list(records) + (mirrored(records) if "mirror" in config.augment else [])
