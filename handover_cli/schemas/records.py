"""The artifacts of the data itself: provenance (`meta`), the frames manifest (slice), the feature store (extract)
and the label journal (label).

Conventions: every list is a list (empty is `[]`), every box is [x1, y1, x2, y2] in original-image
pixels, every number is a plain finite float (NaN and infinities are refused on load), and every file
carries `schema_version`, `kind` and `meta` (toolkit version, creation time, producing command and
config, sha256 of its inputs).
"""

from __future__ import annotations

import datetime as _dt
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, PrivateAttr, model_validator

from handover_cli import __version__
from handover_cli.config import MAX_FRAME_RATE, MAX_TIME_S, MIN_FRAME_RATE, Strict
from handover_cli.io.store import sha256_file
from handover_cli.vocab import COCO_CATEGORIES, COCO_KEYPOINT_NAMES

SCHEMA_VERSION = 1
# A feature store's: 2 adds the optional `world_keypoints` and `hand_points` (MediaPipe's), 3 the optional `hands`
# (MediaPipe Hands'); a store of an older version still reads, as a store without them.
STORE_SCHEMA_VERSION = 3
STORE_SCHEMA_VERSIONS = (1, 2, STORE_SCHEMA_VERSION)

Box = Annotated[list[float], Field(min_length=4, max_length=4, description="[x1, y1, x2, y2] in pixels")]
Keypoint = Annotated[list[float], Field(min_length=3, max_length=3, description="[x, y, score]")]
Point3 = Annotated[list[float], Field(min_length=3, max_length=3, description="[x, y, z] in metres")]
Label = Literal[0, 1]


# --- provenance -----------------------------------------------------------------------------------


class InputFile(Strict):
    path: str
    sha256: str


def input_file(path: Path) -> InputFile:
    return InputFile(path=str(path), sha256=sha256_file(Path(path)))


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


class ArtifactMeta(Strict):
    toolkit_version: str = __version__
    created_at: str = Field(default_factory=now_iso)
    command: str = Field(default_factory=lambda: " ".join(["handover", *sys.argv[1:]]))
    config: dict[str, Any] = {}
    inputs: list[InputFile] = []


class Artifact(Strict):
    schema_version: int = SCHEMA_VERSION
    kind: str
    meta: ArtifactMeta = Field(default_factory=ArtifactMeta)


# --- frames manifest (slice) ----------------------------------------------------------------------


class ManifestFrame(Strict):
    index: int = Field(ge=0, description="frame index in the video")
    time_s: float = Field(ge=0, le=MAX_TIME_S, description="seconds into the video; increases with the index")
    file: str = Field(description="image path relative to the manifest's folder")
    sha256: str


class ManifestVideo(Strict):
    name: str = Field(description="the video's stem; also the frames' sub-folder")
    path: str
    sha256: str
    fps: float = Field(ge=MIN_FRAME_RATE, le=MAX_FRAME_RATE)
    frame_count: int
    width: int
    height: int
    config: dict[str, Any] = Field(default={}, description="the slice options its frames were cut with")
    frames: list[ManifestFrame] = []


class FramesManifest(Artifact):
    kind: Literal["frames_manifest"] = "frames_manifest"
    videos: list[ManifestVideo] = []


# --- feature store (extract) ----------------------------------------------------------------------


def _check_selected(selected: int | None, n: int, what: str) -> None:
    if selected is not None and not 0 <= selected < n:
        raise ValueError(f"{what}.selected={selected} but there are {n} detections")


class ObjectDetection(Strict):
    pred_boxes: list[Box] = []
    scores: list[float] = []
    labels: list[str] = Field(default=[], description="COCO class name of each box")
    selected: int | None = Field(default=None, description="index of the target object (largest box)")

    @model_validator(mode="after")
    def _consistent(self):
        if not len(self.pred_boxes) == len(self.scores) == len(self.labels):
            raise ValueError("pred_boxes, scores and labels must have one entry per detection")
        _check_selected(self.selected, len(self.pred_boxes), "object_detection")
        return self


def _empty(value: list) -> bool:
    """An optional field left out of the file when empty: a store without it reads (and writes) as before."""
    return not value


class Hand(Strict):
    side: Literal["left", "right"] = Field(description="the subject's hand")
    score: float = Field(ge=0, le=1, description="the handedness' confidence")
    landmarks: list[Annotated[list[float], Field(min_length=3, max_length=3)]] = Field(
        min_length=21, max_length=21, description="MediaPipe Hands' 21 landmarks as [x, y, z] in pixels"
    )


class KeypointDetection(Strict):
    pred_boxes: list[Box] = []
    scores: list[float] = []
    pred_keypoints: list[Annotated[list[Keypoint], Field(min_length=17, max_length=17)]] = Field(
        default=[], description="per person, 17 COCO keypoints as [x, y, score]"
    )
    world_keypoints: list[Annotated[list[Point3], Field(min_length=17, max_length=17)]] = Field(
        default=[],
        description="per person, the 17 keypoints' world coordinates (hip-centred metres); [] if none",
        exclude_if=_empty,
    )
    hand_points: list[Annotated[list[Keypoint], Field(min_length=8, max_length=8)]] = Field(
        default=[],
        description="per person, wrist, pinky, index and thumb of the left then the right hand as [x, y, score]",
        exclude_if=_empty,
    )
    hands: list[Hand] = Field(
        default=[], description="the image's hands (extract --hands), whoever's they are; [] if none", exclude_if=_empty
    )
    selected: int | None = Field(default=None, description="index of the selected person (largest box)")

    @model_validator(mode="after")
    def _consistent(self):
        if not len(self.pred_boxes) == len(self.scores) == len(self.pred_keypoints):
            raise ValueError("pred_boxes, scores and pred_keypoints must have one entry per person")
        for name in ("world_keypoints", "hand_points"):
            if getattr(self, name) and len(getattr(self, name)) != len(self.pred_boxes):
                raise ValueError(f"{name} must be empty or have one entry per person")
        _check_selected(self.selected, len(self.pred_boxes), "keypoint_detection")
        return self


class HeadPose(Strict):
    yaw: float
    pitch: float
    roll: float
    box: Box = Field(description="face box from the face detector, [x1, y1, x2, y2]")
    score: float | None = Field(default=None, description="face detector probability; None in legacy files")


class HeadPoseEstimation(Strict):
    predictions: list[HeadPose] = []
    selected: int | None = None

    @model_validator(mode="after")
    def _consistent(self):
        _check_selected(self.selected, len(self.predictions), "head_pose_estimation")
        return self


class FrameRecord(Strict):
    video_name: str
    frame: int = Field(ge=0, description="frame index in its video (a named frame: its position, for order only)")
    name: str | None = Field(
        default=None,
        description="a named frame's file name, its key within the video (an image of a plain folder whose name "
        "has no number, or repeats another's); None: the key is the frame index",
    )
    file: str | None = Field(default=None, description="image path relative to the store; None in legacy files")
    sha256: str | None = None
    width: int | None = None
    height: int | None = None
    time_s: float | None = Field(
        default=None,
        ge=0,
        le=MAX_TIME_S,
        description="seconds into the video, increasing with the frame number; None for all of a video's frames or "
        "none (then frame / --frame-rate)",
    )
    status: str = Field(default="ok", description='"ok" or what went wrong with this frame')
    label: Label | None = None
    object_detection: ObjectDetection = Field(default_factory=ObjectDetection)
    keypoint_detection: KeypointDetection = Field(default_factory=KeypointDetection)
    head_pose_estimation: HeadPoseEstimation = Field(default_factory=HeadPoseEstimation)
    # The previous frame of the same video, for temporal context (`learning.inputs.link_videos`); not stored.
    _previous: FrameRecord | None = PrivateAttr(default=None)
    # The frame's weight in a fit (a kept clip's hard negative weighs `--hard-negative-weight`); not stored.
    _weight: float = PrivateAttr(default=1.0)

    @property
    def previous(self) -> FrameRecord | None:
        # pydantic's own store of private attributes, read directly: windows and context walk these links hundreds
        # of thousands of times in a decision's choice, and `self._previous` through pydantic costs 30 times more
        return self.__pydantic_private__["_previous"]

    @previous.setter
    def previous(self, record: FrameRecord | None) -> None:
        self._previous = record

    @property
    def weight(self) -> float:
        return self.__pydantic_private__["_weight"]

    @weight.setter
    def weight(self, value: float) -> None:
        self._weight = value

    @property
    def key(self) -> str:
        """The frame's identity everywhere (labels, splits, predictions): `<video>/<frame index>`, or
        `<video>/<file name>` for a named frame."""
        return frame_key(self.video_name, self.frame, self.name)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def frame_key(video_name: str, frame: int, name: str | None = None) -> str:
    return f"{video_name}/{frame if name is None else name}"


class ModelInfo(Strict):
    role: Literal["object", "keypoints", "face", "headpose"]
    name: str
    weights: str = Field(description="weights enum name (e.g. COCO_V1) or 'file'")
    weights_file: str | None = None


class ClipSource(Strict):
    """Where a kept clip (`predict --keep-events`) came from: the event it surrounds and the span kept."""

    source: str = Field(description="the input (a file, or a live source) whose frames these are")
    video_name: str
    event: Literal["handover_start"] = "handover_start"
    frame: int = Field(ge=0, description="the frame where the decision turned on")
    time_s: float | None = Field(ge=0, le=MAX_TIME_S, description="that frame's time")
    before_s: float = Field(ge=0, description="seconds kept before the event")
    after_s: float = Field(ge=0, description="seconds kept after it")


class StoreMeta(ArtifactMeta):
    models: list[ModelInfo] = []
    object_classes: list[str] = Field(default=[], description="COCO classes accepted as the object")
    categories: list[str] = Field(default_factory=lambda: list(COCO_CATEGORIES))
    keypoint_names: list[str] = Field(default_factory=lambda: list(COCO_KEYPOINT_NAMES))
    legacy_source: str | None = Field(default=None, description="path of the legacy list file this came from")
    store_id: str | None = Field(
        default=None,
        description="the store's identity, which its label journal records too: given by its first labelled write, "
        "kept by `extract --overwrite`; None before (and in stores of earlier versions)",
    )
    clip: ClipSource | None = Field(
        default=None,
        description="a clip `predict --keep-events` kept around a handover_start; None in any other store",
        exclude_if=lambda value: value is None,
    )


class FeatureStore(Artifact):
    schema_version: int = STORE_SCHEMA_VERSION
    kind: Literal["feature_store"] = "feature_store"
    meta: StoreMeta = Field(default_factory=StoreMeta)
    frames: list[FrameRecord] = []

    @model_validator(mode="after")
    def _unique_keys(self):
        seen: set[str] = set()
        for record in self.frames:
            if record.key in seen:
                raise ValueError(f"frame key {record.key!r} appears twice")
            seen.add(record.key)
        return self

    def by_key(self) -> dict[str, FrameRecord]:
        return {record.key: record for record in self.frames}


# --- labels audit trail (label) -------------------------------------------------------------------


class LabelEvent(Strict):
    key: str
    label: Label | None
    previous: Label | None
    source: str = Field(
        description="how it was set: csv:FILE:LINE, video, ranges, from:FILE, browser, clear; store: found in the "
        "store, set outside handover label"
    )
    user: str
    time: str = Field(default_factory=now_iso)


class LabelsAudit(Artifact):
    kind: Literal["labels"] = "labels"
    store: str = Field(description="the file name of the feature store these labels belong to, when last written")
    store_id: str | None = Field(
        default=None,
        description="the store_id of that store, which binds the journal to it under any name; None in a frames "
        "folder's and in journals of earlier versions (bound by `store`)",
    )
    events: list[LabelEvent] = []
