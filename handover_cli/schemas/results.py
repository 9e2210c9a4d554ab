"""The artifacts of the models: checkpoint header, run configs, splits, metrics (train / eval), prediction lines and
onset events (predict, live too), and the fine-tuned detector's run config and metrics (finetune-detector)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from handover_cli import __version__
from handover_cli.config import FinetuneConfig, SmoothingConfig, Strict, TrainConfig, stored_train
from handover_cli.schemas.records import Artifact, Label

# --- training, splits, metrics (train / eval) -----------------------------------------------------


# The layout of `model.pt` (every method's); `load_predictor` refuses another.
CHECKPOINT_FORMAT = 1


def checkpoint_stamp() -> dict[str, Any]:
    """The entries every method's checkpoint starts with: its format and the toolkit version that wrote it."""
    return {"format": CHECKPOINT_FORMAT, "toolkit_version": __version__}


class CheckpointHeader(BaseModel):
    """What every method's `model.pt` holds besides its weights, checked on load whatever the method; the
    method's own entries (state_dict, ...) are its loader's to check."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    format: Literal[1] = Field(description="CHECKPOINT_FORMAT")
    toolkit_version: str | None = Field(
        default=None, description="the version that wrote it; None: one from before checkpoints recorded it"
    )
    method: str
    representation: str | None = Field(default=None, description="feature methods; image methods have none")
    threshold: float = Field(ge=0, le=1)
    config: TrainConfig

    @field_validator("config", mode="before")
    @classmethod
    def _stored(cls, config: Any) -> Any:
        return stored_train(config)

    @model_validator(mode="after")
    def _agrees_with_config(self):
        for name in ("method", "representation", "threshold"):
            value = getattr(self, name)
            if value is not None and value != getattr(self.config, name):
                raise ValueError(f"{name} {value!r} disagrees with config.{name} {getattr(self.config, name)!r}")
        return self


class Decided(Strict):
    """The window and rule a model decides by, as resolved (its run's `train` holds them as asked: `auto` too)."""

    window: int | str
    smoothing: SmoothingConfig | None = Field(description="None: per frame, at the model's threshold")


class RunConfig(Artifact):
    kind: Literal["run_config"] = "run_config"
    train: TrainConfig = Field(description="the settings as asked (`window` and `smoothing` may be `auto`)")
    decided: Decided | None = Field(
        default=None, description="the window and rule chosen for what `train` asks; None: a run from before it"
    )

    @field_validator("train", mode="before")
    @classmethod
    def _stored(cls, train: Any) -> Any:
        return stored_train(train)


class Split(Strict):
    index: int
    train: list[str] = Field(description="frame keys")
    test: list[str] = Field(description="frame keys")


class SplitsFile(Artifact):
    kind: Literal["splits"] = "splits"
    split_by: Literal["frame", "video", "paper", "stream"] = Field(
        description="stream: by-video folds, each fold's test videos spliced into streams"
    )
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
    window: int | str | None = Field(
        default=None,
        description="the decision window this split's model used (frames, or seconds: 1.5s); None in old files",
    )
    smoothing: SmoothingConfig | None = Field(
        default=None, description="the decision rule this split's model carries; None: per frame, or an old file"
    )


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


class StreamTransition(Strict):
    """A change of the stored label in a stream, and how long the decision took to follow it."""

    kind: Literal["onset", "offset"] = Field(description="onset: 0 -> 1 (an offer begins); offset: 1 -> 0")
    video: str = Field(description="the source video of the first frame with the new label")
    at_s: float = Field(description="stream time of that frame")
    delay_s: float | None = Field(
        description="seconds to the first frame decided as the new label; None: never while the label held "
        "(an onset missed, an offset never off)"
    )
    within_video: bool = Field(description="a change inside one recording (a real one), not where two were spliced")
    already: bool = Field(
        default=False,
        description="the decision had the new label on the frame before the change and on its first frame (an "
        "onset: on since a false start; an offset: off before the offer ended), so no event marks this change; "
        "never also a miss",
    )
    start_s: float | None = Field(
        default=None,
        description="an onset: seconds from the change to the first handover_start inside the offer; None: no start "
        "there (missed, or on before); an offset: None",
    )


class RecordingTally(Strict):
    """What one source recording of a stream holds, for scores resampled over recordings."""

    video: str
    negative_s: float = Field(description="its seconds labelled 0 in this stream")
    negative_on_s: float = Field(description="of those, the seconds decided 1")
    starts: int = Field(description="handover_start events on its frames (none of a stream's opening offer)")
    false_starts: int = Field(description="of those, on frames labelled 0")


class StreamOutcome(Strict):
    """One spliced stream of held-out videos, classified as `predict` would (window, smoothing, events)."""

    stream: str
    split: int
    videos: list[str] = Field(description="its source videos, in order")
    n_frames: int
    duration_s: float
    negative_s: float = Field(description="seconds labelled 0")
    start_events: int = Field(description="handover_start events")
    false_starts: int = Field(description="handover_start events on frames labelled 0")
    frame_accuracy: float = Field(description="decisions against the stored labels")
    transitions: list[StreamTransition] = []
    tallies: list[RecordingTally] = Field(default=[], description="per source recording; [] in old files")


class EventScores(Strict):
    """Scores a rule cannot game by staying on, off or toggling (`learning/stream_scores.py`), with 95 %
    intervals by bootstrap over the source recordings (not over the streams that replicate them)."""

    tolerance_s: float = Field(description="a start no later than this after an offer begins, inside it, is a hit")
    offers: int
    hits: int
    starts: int = Field(description="handover_start events judged (not those in a stream's opening offer)")
    precision: float = Field(description="hits / starts: every other start costs")
    recall: float = Field(description="hits / offers")
    negative_on_fraction: float = Field(description="share of the time without an offer decided 1")
    fresh_onset_median_s: float | None = Field(description="median onset over the offers the decision was off for")
    score: float = Field(description="event F1 x (1 - negative_on_fraction); 0 for always on, never on, toggling")
    false_alarms_per_minute: float = Field(description="false starts and ends never followed, per minute labelled 0")
    miss_rate: float
    offer_recordings: int = Field(description="distinct recordings holding the offers the figures rest on")
    distinct_negative_minutes: float = Field(description="minutes labelled 0, each recording counted once")
    recordings: int
    intervals: dict[str, list[float]] = Field(
        default={}, description="figure -> [low, high], 95 % percentile bootstrap over recordings; {} when not drawn"
    )
    resamples: int = 0


class DelayStats(Strict):
    n: int = Field(description="transitions")
    misses: int = Field(description="transitions the decision never followed while the label held")
    already: int = Field(
        default=0,
        description="transitions the decision had reached before they happened; n = misses + already + "
        "the transitions followed after a delay",
    )
    median_s: float | None = Field(description="over the transitions followed (delay 0 where already reached)")
    p90_s: float | None
    fresh_median_s: float | None = Field(
        default=None, description="over the transitions followed that the decision had not already reached"
    )
    fresh_p90_s: float | None = Field(default=None, description="the 90th percentile of those")


class StreamSummary(Strict):
    """Every stream of every split pooled."""

    n_streams: int
    n_frames: int
    onset: DelayStats = Field(description="offer begins (a 0 -> 1 change): delay to the first decision 1")
    offset: DelayStats = Field(description="offer ends (1 -> 0): delay to the first decision 0")
    negative_minutes: float
    false_starts: int
    false_starts_per_minute: float = Field(description="per minute labelled 0")
    start_events_per_stream: float
    frame_accuracy: float
    real: list[StreamTransition] = Field(default=[], description="the changes inside one recording")
    events: EventScores | None = Field(default=None, description="the headline scores; None in old files")
    seeds: list[int] = Field(default=[], description="fold seeds pooled (eval --seeds); [] for one")
    streams: list[StreamOutcome] = []


class BudgetChoice(Strict):
    """The decision a false-alarm budget chose on the inner streams of one set of training videos."""

    false_alarms_per_hour: float = Field(description="the budget")
    window: int | str
    smoothing: SmoothingConfig
    within_budget: bool = Field(
        description="False: no candidate kept within the budget on the inner streams; the one of fewest false alarms"
    )
    inner_false_alarms_per_hour: float
    inner_recall: float = Field(description="event recall at the tolerance on the inner streams")
    inner_fresh_onset_median_s: float | None


class OperatingPoint(Strict):
    """A false-alarm budget chosen inside each fold's training videos, judged on the fold's outer streams."""

    false_alarms_per_hour: float = Field(description="the budget")
    choices: list[BudgetChoice] = Field(description="each split's choice on its training videos, in split order")
    realised_per_hour: float = Field(description="false alarms per hour on the outer streams")
    realised_interval: list[float] = Field(description="its 95 % interval, by bootstrap over recordings; [] if none")
    events: EventScores = Field(description="the outer streams' headline scores (miss rate, fresh onset, ...)")
    streams: list[StreamOutcome] = []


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
    streams: StreamSummary | None = Field(default=None, description="by stream only")
    operating_points: list[OperatingPoint] = Field(
        default=[], description="by stream, with the decision chosen: one per false-alarm budget; [] in old files"
    )


class Metrics(Artifact):
    kind: Literal["metrics"] = "metrics"
    split_by: Literal["frame", "video", "paper", "stream"]
    n_splits: int
    seed: int
    results: list[MethodResult] = []


class DecisionChoice(Strict):
    """The window and decision rule a model carries, as chosen on streams of its training videos."""

    window: int | str
    smoothing: SmoothingConfig
    latency_budget_s: float = Field(description="the median onset the choice allowed before it cost more")
    candidates: int = Field(description="window x rule candidates judged; 0: none could be (`unchosen`), per frame")
    cost: float | None = Field(description="the chosen candidate's event cost; None when nothing was judged")
    inner: StreamSummary | None = Field(default=None, description="the chosen candidate on the inner streams")
    unchosen: str | None = Field(
        default=None, description="why no candidate was judged (too few videos, an inner fold not fitted); None else"
    )
    false_alarms_per_hour: float | None = Field(
        default=None, description="the budget chosen within (the fastest candidate within it); None: the event cost"
    )
    within_budget: bool | None = Field(
        default=None, description="False: no candidate kept within the budget, the one of fewest false alarms chosen"
    )
    budgets: list[BudgetChoice] = Field(
        default=[], description="what each budget of `decisions.BUDGETS_PER_HOUR` would choose on the inner streams"
    )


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
    decision: DecisionChoice | None = Field(
        default=None, description="the window and rule chosen on training videos; None when they were given"
    )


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
    smoothed: float | None = Field(default=None, description="the EMA of the probability with --smoothing ema")
    decision: Label | None = Field(description="after smoothing, when --smoothing is set")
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
