"""Every artifact the toolkit writes, as a versioned pydantic schema, plus the reader for the authors'
legacy feature-store layout (a bare JSON list with inconsistent shapes).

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

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from handover_cli import __version__
from handover_cli.devices import DeviceName
from handover_cli.errors import SchemaError
from handover_cli.io.store import read_json, sha256_file, validate, validation_message
from handover_cli.selection import largest_index, select_face
from handover_cli.vocab import COCO_CATEGORIES, COCO_KEYPOINT_NAMES

SCHEMA_VERSION = 1
# The detector's input sides (--min-size / --max-size): a smaller input breaks the detector's feature pyramid.
MIN_DETECTOR_SIDE, MAX_DETECTOR_SIDE = 32, 8192
# Seeds numpy and torch both take.
MAX_SEED = 2**32 - 1

Box = Annotated[list[float], Field(min_length=4, max_length=4, description="[x1, y1, x2, y2] in pixels")]
Keypoint = Annotated[list[float], Field(min_length=3, max_length=3, description="[x, y, score]")]
Label = Literal[0, 1]


class Strict(BaseModel):
    # NaN and infinities are not JSON and poison every fit and score downstream: refused in every artifact.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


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
    time_s: float = Field(ge=0)
    file: str = Field(description="image path relative to the manifest's folder")
    sha256: str


class ManifestVideo(Strict):
    name: str = Field(description="the video's stem; also the frames' sub-folder")
    path: str
    sha256: str
    fps: float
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


class KeypointDetection(Strict):
    pred_boxes: list[Box] = []
    scores: list[float] = []
    pred_keypoints: list[Annotated[list[Keypoint], Field(min_length=17, max_length=17)]] = Field(
        default=[], description="per person, 17 COCO keypoints as [x, y, score]"
    )
    selected: int | None = Field(default=None, description="index of the selected person (largest box)")

    @model_validator(mode="after")
    def _consistent(self):
        if not len(self.pred_boxes) == len(self.scores) == len(self.pred_keypoints):
            raise ValueError("pred_boxes, scores and pred_keypoints must have one entry per person")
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
        description="a named frame's file name, its key within the video (images of a plain folder whose names "
        "are not all uniquely numbered); None: the key is the frame index",
    )
    file: str | None = Field(default=None, description="image path relative to the store; None in legacy files")
    sha256: str | None = None
    width: int | None = None
    height: int | None = None
    time_s: float | None = None
    status: str = Field(default="ok", description='"ok" or what went wrong with this frame')
    label: Label | None = None
    object_detection: ObjectDetection = Field(default_factory=ObjectDetection)
    keypoint_detection: KeypointDetection = Field(default_factory=KeypointDetection)
    head_pose_estimation: HeadPoseEstimation = Field(default_factory=HeadPoseEstimation)
    # The previous frame of the same video, for temporal context (`learning.inputs.link_videos`); not stored.
    _previous: FrameRecord | None = PrivateAttr(default=None)

    @property
    def previous(self) -> FrameRecord | None:
        return self._previous

    @previous.setter
    def previous(self, record: FrameRecord | None) -> None:
        self._previous = record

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


class StoreMeta(ArtifactMeta):
    models: list[ModelInfo] = []
    object_classes: list[str] = Field(default=[], description="COCO classes accepted as the object")
    categories: list[str] = Field(default_factory=lambda: list(COCO_CATEGORIES))
    keypoint_names: list[str] = Field(default_factory=lambda: list(COCO_KEYPOINT_NAMES))
    legacy_source: str | None = Field(default=None, description="path of the legacy list file this came from")


class FeatureStore(Artifact):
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
    source: str = Field(description="how it was set: csv:FILE:LINE, video, ranges, from:FILE, browser, clear")
    user: str
    time: str = Field(default_factory=now_iso)


class LabelsAudit(Artifact):
    kind: Literal["labels"] = "labels"
    store: str = Field(description="the feature store these labels belong to")
    events: list[LabelEvent] = []


# --- training, splits, metrics (train / eval) -----------------------------------------------------


class TrainConfig(Strict):
    representation: str = "relative"
    method: str = "mlp"
    preset: str = "default"
    hidden: list[int] = [256, 128]
    lr: float = 2e-3
    weight_decay: float = 0.0
    batch_size: int = 128
    epochs: int = 120
    patience: int = Field(default=0, description="early-stopping patience in epochs; 0 disables it")
    val_fraction: float = Field(default=0.0, description="part of the training split held out for early stopping")
    val_split_by: Literal["frame", "video"] = Field(
        default="frame", description="the early-stopping part: random frames, or whole videos (eval by video uses this)"
    )
    standardize: bool = True
    no_object_rule: bool = Field(default=True, description="a frame with no detected object is never a handover")
    threshold: float = 0.5
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    device: DeviceName = "cpu"
    extra: dict[str, Any] = Field(default={}, description="method-specific settings (image baselines)")
    context: int = Field(
        default=0, ge=0, le=100, description="previous frames of the video whose mean and delta are added"
    )
    without: list[Literal["object", "keypoints", "head-pose", "confidences"]] = Field(
        default=[], description="perception modules whose feature columns are left out (ablation)"
    )
    augment: list[Literal["mirror"]] = Field(default=[], description="training copies: mirror = the other hand")


class CheckpointHeader(BaseModel):
    """What every method's `model.pt` holds besides its weights, checked on load whatever the method; the
    method's own entries (state_dict, ...) are its loader's to check."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    format: int
    method: str
    representation: str | None = Field(default=None, description="feature methods; image methods have none")
    threshold: float = Field(ge=0, le=1)
    config: TrainConfig

    @model_validator(mode="after")
    def _agrees_with_config(self):
        for name in ("method", "representation", "threshold"):
            value = getattr(self, name)
            if value is not None and value != getattr(self.config, name):
                raise ValueError(f"{name} {value!r} disagrees with config.{name} {getattr(self.config, name)!r}")
        return self


class RunConfig(Artifact):
    kind: Literal["run_config"] = "run_config"
    train: TrainConfig


class Split(Strict):
    index: int
    train: list[str] = Field(description="frame keys")
    test: list[str] = Field(description="frame keys")


class SplitsFile(Artifact):
    kind: Literal["splits"] = "splits"
    split_by: Literal["frame", "video", "paper"]
    n_splits: int
    seed: int
    test_fraction: float = 0.2
    splits: list[Split] = []


class MetricValues(Strict):
    accuracy: float
    precision: float
    recall: float
    f1: float
    roc_auc: float | None = Field(description="None when the test set holds one class only")


class SplitMetrics(MetricValues):
    n_train: int
    n_test: int
    confusion: list[list[int]] = Field(description="[[tn, fp], [fn, tp]]")


class VideoResult(Strict):
    """One test video, its frames pooled over the splits that held it out."""

    video: str
    n: int
    label_share: float = Field(description="share of its frames that are handovers, under this scoring")
    accuracy: float
    mean_probability: float


class Interval(Strict):
    """A percentile bootstrap interval over test videos (videos drawn with replacement, frames pooled)."""

    level: float = 0.95
    resamples: int
    seed: int
    accuracy: list[float] = Field(description="[low, high]")
    roc_auc: list[float] = Field(default=[], description="[low, high]; [] when no resample held both classes")


class MethodResult(Strict):
    representation: str
    method: str
    scoring: Literal["rule", "stored"] = Field(
        default="stored",
        description="rule: a frame with no detected object counts as label 0 (the paper's); stored: the stored label",
    )
    mean: MetricValues
    std: MetricValues
    pooled: MetricValues | None = Field(default=None, description="over the test predictions of all splits")
    splits: list[SplitMetrics]
    per_video: list[VideoResult] = Field(default=[], description="by video only")
    interval: Interval | None = Field(default=None, description="by video only")


class Metrics(Artifact):
    kind: Literal["metrics"] = "metrics"
    split_by: Literal["frame", "video", "paper"]
    n_splits: int
    seed: int
    results: list[MethodResult] = []


class TrainMetrics(Artifact):
    """`train`'s metrics.json: the fitted model scored on its training part and its early-stopping part."""

    kind: Literal["train_metrics"] = "train_metrics"
    representation: str
    method: str
    n_excluded: int = Field(description="frames of the store left out: status not ok, or unlabelled")
    epochs_run: int
    best_epoch: int | None = Field(description="the epoch whose weights were kept; None without early stopping")
    training: SplitMetrics
    validation: SplitMetrics | None = Field(description="None when no validation part was held out")


# --- predictions (predict): JSON lines, one per frame, plus onset events ----------------------------


class PredictionLine(Strict):
    """One frame's prediction. Frames whose status is not "ok" are not classified: probability, decision
    and has_object are None and features is empty."""

    key: str
    video_name: str
    frame: int
    file: str | None = Field(description="image path relative to the output file's folder (stdout: the cwd)")
    time_s: float | None
    status: str
    has_object: bool | None
    probability: float | None = Field(description="the classifier's P(handover), no-object rule applied")
    smoothed: float | None = Field(default=None, description="the EMA of the probability with --smooth ema")
    decision: Label | None = Field(description="after smoothing, when --smooth is set")
    features: dict[str, float] = Field(default={}, description="the model's feature vector, by name")


class OnsetEvent(Strict):
    """A change of one video's (smoothed) decision: what a robot acts on."""

    event: Literal["handover_start", "handover_end"]
    time: float | None = Field(description="time_s of the frame where the decision changed")
    frame: int
    video_name: str


class LiveTiming(Strict):
    """When a live frame was captured (its read returned) and decided, as Unix times in seconds, and the
    latency between the two (measured on a monotonic clock)."""

    captured_at: float
    decided_at: float
    latency_s: float = Field(ge=0)


class LivePredictionLine(LiveTiming, PredictionLine):
    """A `PredictionLine` of a camera or stream (`predict --camera/--source`): every old field, plus timing."""


class LiveOnsetEvent(LiveTiming, OnsetEvent):
    """An `OnsetEvent` of a camera or stream, with the timing of the frame that caused it."""


# --- detector fine-tuning (finetune-detector) ------------------------------------------------------


class FinetuneConfig(Strict):
    coco: str = Field(description="COCO-format annotation file")
    images: str = Field(description="folder holding the annotation file's images")
    categories: list[str] = Field(min_length=1, description="COCO category names to detect")
    arch: Literal["resnet50", "mobilenet"] = "resnet50"
    iterations: int = 6000
    batch_size: int = 2
    lr: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_iterations: int = Field(default=100, description="linear learning-rate warm-up")
    val_fraction: float = Field(default=0.2, description="part of the subset's images held out for box AP")
    min_size: int = Field(default=800, description="shorter image side the detector resizes to")
    max_size: int = 1333
    rois_per_image: int = Field(default=512, description="proposals sampled per image for the box head's loss")
    from_scratch: bool = Field(default=False, description="random initialisation instead of the COCO weights")
    seed: int = 0
    device: DeviceName = "auto"


class DetectorRunConfig(Artifact):
    kind: Literal["detector_run_config"] = "detector_run_config"
    finetune: FinetuneConfig


class DetectorMetrics(Artifact):
    """Held-out box AP (pycocotools, IoU 0.50:0.95, all areas, 100 detections) of a fine-tuned detector."""

    kind: Literal["detector_metrics"] = "detector_metrics"
    arch: Literal["resnet50", "mobilenet"]
    categories: list[str] = Field(description="the detector's classes, without the background")
    n_train_images: int
    n_train_boxes: int
    n_val_images: int
    n_val_boxes: int
    iterations: int
    final_loss: float = Field(description="mean training loss over the last 50 iterations")
    seconds: float
    box_ap: float | None = Field(description="None without a held-out part")
    box_ap50: float | None
    box_ap75: float | None
    per_category_ap: dict[str, float | None] = {}


# --- loading feature stores, including the authors' legacy layout ---------------------------------


def load_feature_store(path: Path, notice=None) -> FeatureStore:
    """Load a feature store; a legacy list file is normalised and `notice` (a callable) is told so."""
    path = Path(path)
    data = read_json(path, "feature store")
    if isinstance(data, list):
        store = normalise_legacy(data, path)
        if notice is not None:
            notice(f"{path}: legacy list layout (authors' release), normalised on load: {len(store.frames)} frames")
        return store
    if not isinstance(data, dict) or data.get("kind", "feature_store") != "feature_store":
        kind = data.get("kind") if isinstance(data, dict) else type(data).__name__
        raise SchemaError(f"{path}: not a feature store (kind {kind!r}); give the JSON that `handover extract` wrote")
    check_schema_version(path, data)
    return _validate_store(path, data)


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


def check_schema_version(path: Path, data: dict) -> None:
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise SchemaError(
            f"{path}: schema_version {version!r} is not supported by handover {__version__} "
            f"(expects {SCHEMA_VERSION}); re-create the file with this version"
        )


def load_frames_manifest(path: Path) -> FramesManifest:
    """Load a `frames.json` that `handover slice` wrote; errors name the file and the field."""
    path = Path(path)
    data = read_json(path, "frames manifest")
    if not isinstance(data, dict) or data.get("kind") != "frames_manifest":
        kind = data.get("kind") if isinstance(data, dict) else type(data).__name__
        raise SchemaError(f"{path}: not a frames manifest (kind {kind!r}); give the frames.json `handover slice` wrote")
    check_schema_version(path, data)
    return validate(path, FramesManifest, data)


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
