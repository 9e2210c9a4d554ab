"""Loading the feature store and the frames manifest, errors naming the file and the field; the authors' legacy
feature-store layout (a bare JSON list with inconsistent shapes) is normalised on load.

Time within a video is checked here, so every command that reads a store or a manifest gets the same rule: a
video's frames (those with status ok) are all timed or none are, and their times increase with the frame number.
A video whose records are out of frame order is sorted (the store with a notice); times that stand still or run
backwards are refused, naming the video, the two frames and their times. A video mixing timed and untimed frames
is refused rather than filled: frame / --frame-rate need not fall between the times it has (a live clock, a
manifest at the video's own fps), and no extract writes one (a manifest times every frame, a folder none).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path

from pydantic import ValidationError

from handover_cli import __version__
from handover_cli.console import plural
from handover_cli.errors import SchemaError
from handover_cli.io.store import read_json, validate, validation_message
from handover_cli.schemas.records import (
    SCHEMA_VERSION,
    STORE_SCHEMA_VERSIONS,
    FeatureStore,
    FramesManifest,
    StoreMeta,
    frame_key,
    input_file,
)
from handover_cli.selection import largest_index, select_face


def load_feature_store(path: Path, notice=None) -> FeatureStore:
    """Load a feature store, each video's frames in frame order with increasing times; a legacy list file is
    normalised, and `notice` (a callable) is told of that and of frames put in order."""
    path = Path(path)
    data = read_json(path, "feature store", "write one with `handover extract FRAMES -o FILE`")
    if isinstance(data, list):
        store = normalise_legacy(data, path)
        if notice is not None:
            notice(f"{path}: legacy list layout (authors' release), normalised on load: {len(store.frames)} frames")
        return _in_frame_order(path, store, notice)
    # A store from before `kind` has its schema_version; an object with neither is no artifact of this toolkit.
    is_store = isinstance(data, dict) and data.get("kind", "feature_store") == "feature_store"
    if not is_store or not data.keys() & {"kind", "schema_version"}:
        raise SchemaError(f"{path}: not a feature store ({_what(data)}); give the JSON that `handover extract` wrote")
    check_schema_version(path, data, STORE_SCHEMA_VERSIONS)
    return _in_frame_order(path, _validate_store(path, data), notice)


def _in_frame_order(path: Path, store: FeatureStore, notice: Callable[[str], None] | None) -> FeatureStore:
    """Each video's records in frame order, in the places its records hold among other videos'; its times
    checked (`check_video_times`)."""
    places: dict[str, list[int]] = {}
    for place, record in enumerate(store.frames):
        places.setdefault(record.video_name, []).append(place)
    moved = []
    for video, at in places.items():
        records = [store.frames[place] for place in at]
        ordered = sorted(records, key=lambda record: record.frame)
        check_video_times(path, video, [(r.frame, r.time_s) for r in ordered if r.ok], "re-extract the store")
        if any(a is not b for a, b in zip(records, ordered, strict=True)):
            moved.append(video)
            for place, record in zip(at, ordered, strict=True):
                store.frames[place] = record
    if moved and notice is not None:
        notice(
            f"{path}: frames out of frame order in {plural(len(moved), 'video')} (first {moved[0]}); sorted by "
            "frame number, along which their times increase"
        )
    return store


def check_video_times(path: Path, video: str, frames: Sequence[tuple[int, float | None]], fix: str) -> None:
    """One video's (frame number, time_s) in frame order: all timed or none, each time after the one before."""
    timed = [(frame, time_s) for frame, time_s in frames if time_s is not None]
    if timed and len(timed) < len(frames):
        untimed = next(frame for frame, time_s in frames if time_s is None)
        raise SchemaError(
            f"{path}: video {video}: frame {timed[0][0]} has a time_s, frame {untimed} none; a video's frames are "
            f"all timed or none are ({fix}, or remove time_s from all its frames)"
        )
    for (before, earlier), (frame, time_s) in pairwise(timed):
        if not time_s > earlier:
            raise SchemaError(
                f"{path}: video {video}: frame {frame} at {time_s:.10g} s is not after frame {before} at "
                f"{earlier:.10g} s; times must increase with the frame number ({fix})"
            )


def _validate_store(path: Path, data: dict) -> FeatureStore:
    """Validate, naming the frame by its key (not its position) when the problem is in one frame's record."""
    try:
        return FeatureStore.model_validate(data)
    except ValidationError as err:
        loc = err.errors()[0]["loc"]
        frames = data.get("frames")
        # Not when the key itself is the problem (missing, or not a video name and a frame index).
        if len(loc) >= 3 and loc[0] == "frames" and loc[2] not in ("video_name", "frame") and isinstance(frames, list):
            record = frames[loc[1]]
            if isinstance(record, dict) and {"video_name", "frame"} <= record.keys():
                key = frame_key(record["video_name"], record["frame"])
                raise SchemaError(validation_message(f"{path}: frame {key}", err)) from err
        raise SchemaError(validation_message(path, err)) from err


_JSON_TYPES = {type(None): "null", int: "number", float: "number", str: "string", list: "array"}


def _what(data: object) -> str:
    """What a JSON file that is not the artifact asked for holds, as its message says it: its kind, or its type."""
    if isinstance(data, dict):
        return f"kind {data['kind']!r}" if "kind" in data else "an object with no kind or schema_version"
    if isinstance(data, bool):
        return f"a JSON {str(data).lower()}"
    return f"a JSON {_JSON_TYPES.get(type(data), type(data).__name__)}"


def check_schema_version(path: Path, data: dict, accepted: tuple[int, ...] = (SCHEMA_VERSION,)) -> None:
    version = data.get("schema_version")
    if version not in accepted:
        *others, last = map(str, accepted)
        expected = f"{', '.join(others)} or {last}" if others else last
        raise SchemaError(
            f"{path}: schema_version {version!r} is not supported by handover {__version__} "
            f"(expects {expected}); re-create the file with this version"
        )


def load_frames_manifest(path: Path) -> FramesManifest:
    """Load a `frames.json` that `handover slice` wrote; errors name the file and the field."""
    path = Path(path)
    give = "give the frames.json `handover slice` wrote"
    data = read_json(path, "frames manifest", give)
    if not isinstance(data, dict) or data.get("kind") != "frames_manifest":
        raise SchemaError(f"{path}: not a frames manifest ({_what(data)}); {give}")
    check_schema_version(path, data)
    manifest = validate(path, FramesManifest, data)
    owners: dict[str, str] = {}
    for video in manifest.videos:
        video.frames.sort(key=lambda frame: frame.index)
        for before, frame in pairwise(video.frames):
            if frame.index == before.index:
                raise SchemaError(f"{path}: video {video.name}: index {frame.index} appears twice; {give}")
        for frame in video.frames:
            file = os.path.normpath(frame.file)
            if file in owners:
                raise SchemaError(
                    f"{path}: video {video.name}: index {frame.index} names the file of {owners[file]} "
                    f"({frame.file}); each frame has a file of its own: {give}"
                )
            owners[file] = f"{video.name} index {frame.index}"
        check_video_times(path, video.name, [(f.index, f.time_s) for f in video.frames], give)
    return manifest


def _as_list(value) -> list:
    if value is None:
        return []
    return value if isinstance(value, list) else [value]


def _depth(value) -> int:
    depth = 0
    while isinstance(value, list) and value:
        depth += 1
        value = value[0]
    return depth


def _legacy_triples(predictions) -> list[list[float]]:
    """`[y, p, r]`, `[[y, p, r]]`, `[[y, p, r], [y, p, r]]` or `[]` -> a list of triples."""
    if not predictions:
        return []
    if _depth(predictions) == 1:
        return [list(map(float, predictions))]
    return [list(map(float, triple)) for triple in predictions]


def _legacy_face_boxes(boxes) -> list[list[float]]:
    """Legacy face boxes are [x, y, w, h], alone or in a list."""
    if not boxes:
        return []
    if _depth(boxes) == 1:
        boxes = [boxes]
    return [[float(x), float(y), float(x) + float(w), float(y) + float(h)] for x, y, w, h in boxes]


def _legacy_boxes(boxes) -> list[list[float]]:
    if not boxes:
        return []
    if _depth(boxes) == 1:
        boxes = [boxes]
    return [list(map(float, box)) for box in boxes]


def _legacy_keypoints(keypoints) -> list[list[list[float]]]:
    """17 rows of [x, y, score] (one person) or a list of such (several) -> per person."""
    if not keypoints:
        return []
    if _depth(keypoints) == 2:
        keypoints = [keypoints]
    return [[list(map(float, row)) for row in person] for person in keypoints]


def _legacy_record(item: dict, object_class: str) -> dict:
    obj = item.get("object_detection") or {}
    obj_boxes = _legacy_boxes(obj.get("pred_boxes"))
    kp = item.get("keypoint_detection") or {}
    person_boxes = _legacy_boxes(kp.get("pred_boxes"))
    people = _legacy_keypoints(kp.get("pred_keypoints"))
    head = item.get("head_pose_estimation") or {}
    triples = _legacy_triples(head.get("predictions"))
    face_boxes = _legacy_face_boxes(head.get("pred_boxes"))
    if len(face_boxes) < len(triples):
        # A pose without its box cannot be placed; keep the poses, with a zero box as the marker.
        face_boxes += [[0.0, 0.0, 0.0, 0.0]] * (len(triples) - len(face_boxes))
    person = largest_index(person_boxes)
    faces = [
        {"yaw": y, "pitch": p, "roll": r, "box": box, "score": None}
        for (y, p, r), box in zip(triples, face_boxes, strict=False)
    ]
    return {
        "video_name": str(item["video_name"]),
        "frame": int(item["frame"]),
        "label": item.get("label"),
        "object_detection": {
            "pred_boxes": obj_boxes,
            "scores": [float(s) for s in _as_list(obj.get("scores"))],
            "labels": [object_class] * len(obj_boxes),
            "selected": largest_index(obj_boxes),
        },
        "keypoint_detection": {
            "pred_boxes": person_boxes,
            "scores": [float(s) for s in _as_list(kp.get("scores"))],
            "pred_keypoints": people,
            "selected": person,
        },
        "head_pose_estimation": {
            "predictions": faces,
            "selected": select_face(
                [face["box"] for face in faces],
                people[person] if person is not None and person < len(people) else None,
                person_boxes[person] if person is not None else None,
            ),
        },
    }


def normalise_legacy(items: list, path: Path, object_class: str = "apple") -> FeatureStore:
    """The authors' released list layout -> a FeatureStore; errors name the item and field."""
    frames = []
    for position, item in enumerate(items):
        if not isinstance(item, dict):
            raise SchemaError(f"{path}: legacy item {position}: expected an object, got {type(item).__name__}")
        for field in ("video_name", "frame"):
            if field not in item:
                raise SchemaError(f"{path}: legacy item {position}: field '{field}' is missing")
        try:
            frames.append(_legacy_record(item, object_class))
        except (TypeError, ValueError, OverflowError) as err:
            raise SchemaError(f"{path}: legacy item {position} ({item['video_name']}/{item['frame']}): {err}") from err
    meta = StoreMeta(
        object_classes=[object_class],
        legacy_source=str(path),
        inputs=[input_file(path)],
        config={"legacy": True, "object_class": object_class},
    )
    return _validate_store(path, {"meta": meta.model_dump(), "frames": frames})
