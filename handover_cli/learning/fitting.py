"""What `train` and `eval` share to fit a model: the frames a store gives to learn from (`usable_frames`;
`training_frames` over a base store and kept clips), the fit by method name (`fit_method`), and the -o folder
check that keeps one command's run folder from another's (`check_run_folder`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from handover_cli.console import Reporter, plural
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import refuse_file_for_folder
from handover_cli.labels.book import open_store
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.methods import CHECKPOINT, METHODS, Predictor
from handover_cli.learning.splits import SPLITS_FILE
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE, check_frame_rate, fill_times, times_notice
from handover_cli.schemas import FeatureStore, FrameRecord, TrainConfig

# The file that marks a folder as each command's output: a folder holding one is refused as the other's -o, whose
# metrics.json would replace its own.
RUN_MARKS = {"train": CHECKPOINT, "eval": SPLITS_FILE}


def check_run_folder(out_dir: Path, command: str) -> None:
    """Refuse an -o that is a file, or a folder that holds another command's output (a folder of the command's own
    is written again): before the store is read."""
    refuse_file_for_folder(out_dir)
    for other, mark in RUN_MARKS.items():
        if other != command and (out_dir / mark).exists():
            raise OutputError(f"{out_dir}: holds `handover {other}`'s {mark}; give {command} another -o folder")


def usable_frames(
    store_path: Path, reporter: Reporter, frame_rate: float = DEFAULT_FRAME_RATE
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """The store, its frames fit to learn from (status ok and labelled, each with a time: frame / `frame_rate`
    where the store has none), and how many were left out.
    Raises one clear line for an empty, failed, unlabelled or one-class store."""
    store, usable, excluded = _labelled_frames(store_path, reporter, frame_rate)
    _check_classes(usable, str(store_path))
    return store, usable, excluded


def _labelled_frames(
    store_path: Path, reporter: Reporter, frame_rate: float, required: bool = True
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """`usable_frames` without the check of classes; a store with no label is left out with a notice where not
    `required` (a kept clip nobody has marked yet)."""
    check_frame_rate(frame_rate)
    store = open_store(store_path, notice=reporter.notice)
    frames = store.frames
    if not frames:
        raise InputError(f"{store_path}: the store holds no frames; run `handover extract` on some frames first")
    ok = [record for record in frames if record.ok]
    link_videos(ok)  # unlabelled frames still give their successors temporal context
    if not ok:
        raise InputError(
            f"{store_path}: none of its {len(frames)} frames has status ok; fix the frames, re-run `handover extract`"
        )
    usable = [record for record in ok if record.label is not None]
    if not usable and not required:
        reporter.notice(f"{store_path}: no frame is labelled, left out; mark it with `handover label {store_path}`")
        return store, [], len(frames)
    if not usable:
        raise InputError(f"{store_path}: no frame is labelled; label frames with `handover label {store_path}` first")
    filled = fill_times(ok, frame_rate)
    if filled:
        reporter.notice(times_notice(str(store_path), filled, len(ok), frame_rate))
    excluded = len(frames) - len(usable)
    if excluded:
        reporter.notice(
            f"{store_path}: {excluded} of {len(frames)} frames left out "
            f"({len(frames) - len(ok)} with status not ok, {len(ok) - len(usable)} unlabelled)"
        )
    return store, usable, excluded


def _check_classes(usable: Sequence[FrameRecord], where: str) -> None:
    classes = {record.label for record in usable}
    if len(classes) < 2:
        (only,) = classes
        raise InputError(
            f"{where}: all {len(usable)} labelled frames have label {only}; "
            "label frames of both classes (1 = handover, 0 = not)"
        )


def training_frames(
    store_paths: Sequence[Path], reporter: Reporter, frame_rate: float, hard_negative_weight: float
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """The first store and the frames to learn from of all of them: a base store and kept clips (`predict
    --keep-events`), whose frames labelled 0 weigh `hard_negative_weight`; a store after the first with no label is
    left out with a notice. A frame key in two stores is taken
    once, from the first, where its records agree (detections, time and label: overlapping clips); otherwise it
    is refused, naming both stores."""
    if len(store_paths) == 1:
        return usable_frames(store_paths[0], reporter, frame_rate)
    first, records, excluded = None, [], 0
    taken: dict[str, tuple[FrameRecord, Path]] = {}
    for index, path in enumerate(store_paths):
        store, usable, left = _labelled_frames(path, reporter, frame_rate, required=index == 0)
        first, excluded = first or store, excluded + left
        for record in usable:
            if record.key in taken:
                _check_same(record, path, *taken[record.key])
                continue
            if store.meta.clip is not None and record.label == 0:
                record.weight = hard_negative_weight
            taken[record.key] = (record, path)
            records.append(record)
    _check_classes(records, f"{store_paths[0]} and {plural(len(store_paths) - 1, 'more store')}")
    return first, records, excluded


def _check_same(record: FrameRecord, path: Path, earlier: FrameRecord, earlier_path: Path) -> None:
    mine, theirs = (r.model_dump(exclude={"file", "sha256"}) for r in (record, earlier))
    if mine != theirs:
        what = f"label {earlier.label} there" if record.label != earlier.label else "detections there"
        raise InputError(
            f"{path}: frame {record.key} is in {earlier_path} too, with {what}; train on one of them, or "
            f"clear it in one (`handover label {path} --ranges {record.video_name}:{record.frame}-{record.frame}=u`)"
        )


def check_method(method: str) -> None:
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


def fit_method(records: Sequence[FrameRecord], config: TrainConfig, store_path: Path, reporter: Reporter) -> Predictor:
    check_method(config.method)
    return METHODS[config.method](records, config, Path(store_path).parent, reporter)
