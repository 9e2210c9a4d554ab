"""Every setting a command takes, as a pydantic model whose `Field` constraints are the checks, and the one place
that turns a validation error into words.

A config error carries the field, the value and the problem (`errors.ConfigError`); its own line names the field,
and the command line's error guard (`cli.main`) names the flag instead: `batch_size` -> `--batch-size`, unless the
command registers another flag for the field. The defaults here are the command line's: `TrainConfig()` is what
`handover train FEATS` fits and `ExtractConfig()` what `handover extract` runs, and the CLI's option groups read
theirs from these models. Importable without torch, so `--help` stays fast.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

import annotated_types
from pydantic import AliasChoices, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from handover_cli.devices import DeviceName, PrecisionName
from handover_cli.errors import NO_VALUE, ConfigError

# The detector's input sides (--min-size / --max-size): a smaller input breaks the detector's feature pyramid.
MIN_DETECTOR_SIDE, MAX_DETECTOR_SIDE = 32, 8192
# Seeds numpy and torch both take.
MAX_SEED = 2**32 - 1
# Upper bounds of the numeric options, far beyond any useful value: past them a run never ends or cannot allocate.
MAX_EPOCHS = 1_000_000
MAX_BATCH = 1_000_000
MAX_WIDTH = 65_536
MAX_ITERATIONS = 10_000_000
# Windows and hysteresis's run in frames.
MAX_WINDOW = 1000
# Adam's weight decay: past 1 it only shrinks the weights to 0, and past float32's range (3.4e38) the loss is NaN.
MAX_WEIGHT_DECAY = 1000.0
# A false-alarm budget above one a second is no budget.
MAX_FALSE_ALARMS_PER_HOUR = 3600.0
# A day: beyond it a wait overflows the platform's timeout (threading.TIMEOUT_MAX) and no source is that slow.
MAX_STALL_S = 86_400.0
# Windows, hysteresis's minimum duration and the EMA's time constant in seconds: at most 10 minutes, at least 1 ms
# (their resolution: "1.5s" keeps three decimals).
MIN_SPAN_S, MAX_SPAN_S = 0.001, 600.0
# Frame rates (--frame-rate, a frames manifest's fps, a video's): one frame in 1000 s to beyond any camera; below,
# a frame's time (frame number / rate) overflows to infinity.
MIN_FRAME_RATE, MAX_FRAME_RATE = 0.001, 10_000.0
# A frame's time_s, about 31 years: a float still resolves a microsecond there, and times added end to end (the
# stream protocol splices videos) stay finite.
MAX_TIME_S = 1e9
SECONDS = re.compile(r"([0-9]+(?:\.[0-9]+)?)s", re.ASCII)

M = TypeVar("M", bound=BaseModel)


class Strict(BaseModel):
    """The base of every config and every artifact."""

    # NaN and infinities are not JSON and poison every fit and score downstream: refused everywhere.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# --- the one translation: validation error -> field, value, problem ------------------------------------------


def option_error(err: ValidationError) -> ConfigError:
    """The first problem of a config's ValidationError as a ConfigError; ranges are worded from the field's
    declared bounds, so a value below or above the range reads the same."""
    first = err.errors()[0]
    loc = first["loc"]
    field = str(loc[0]) if loc else "config"
    value = first.get("input", NO_VALUE)
    if isinstance(value, dict) or not loc:
        value = NO_VALUE
    return ConfigError(field, _problem(first, _bounds(err.title, loc)), value)


def ascii_digits(text: str) -> bool:
    """Whether `text` is digits 0-9 only, few enough for `int`: `str.isdigit` also takes `²`, which `int` refuses,
    and `int` refuses more digits than `sys.get_int_max_str_digits()` (4300; 0 is no limit)."""
    limit = sys.get_int_max_str_digits()
    return text.isascii() and text.isdigit() and (limit == 0 or len(text) <= limit)


def build(model: type[M], /, **values: Any) -> M:
    """`model(**values)`, a bad value raised as a ConfigError."""
    try:
        return model(**values)
    except ValidationError as err:
        raise option_error(err) from None


def _problem(error: Mapping[str, Any], bounds: dict[str, float]) -> str:
    kind, ctx = error["type"], error.get("ctx", {})
    if kind == "finite_number":
        return "must be a finite number"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        whole = isinstance(error.get("input"), int) and not isinstance(error.get("input"), bool)
        return _range_words(bounds or ctx, whole)
    if kind == "literal_error":
        return f"must be {ctx['expected']}"
    if kind == "value_error":
        return str(ctx["error"])
    return error["msg"]


def _bounds(title: str, loc: tuple) -> dict[str, float]:
    """The declared bounds (gt, ge, lt, le) of the field at `loc` of the config named `title`; {} when unknown."""
    model = _all_configs().get(title)
    if model is None or len(loc) != 1 or loc[0] not in model.model_fields:
        return {}
    found: dict[str, float] = {}
    for item in model.model_fields[loc[0]].metadata:
        for name in ("gt", "ge", "lt", "le"):
            if isinstance(item, getattr(annotated_types, name.capitalize())):
                found[name] = getattr(item, name)
    return found


def _range_words(bounds: Mapping[str, Any], whole: bool) -> str:
    """`must be 1 to 1024` for a whole number, `must be in [0, 1)` for a fraction, one-sided bounds in words."""
    number = {name: _number(value) for name, value in bounds.items() if name in ("gt", "ge", "lt", "le")}
    low = "ge" in number or "gt" in number
    high = "le" in number or "lt" in number
    if low and high:
        if whole and "ge" in number and "le" in number:
            return f"must be {number['ge']} to {number['le']}"
        left = f"[{number['ge']}" if "ge" in number else f"({number['gt']}"
        right = f"{number['le']}]" if "le" in number else f"{number['lt']})"
        return f"must be in {left}, {right}"
    if number.get("gt") == "0":
        return "must be positive"
    if number.get("ge") == "0":
        return "must not be negative"
    words = {"ge": "at least", "gt": "greater than", "le": "at most", "lt": "less than"}
    name = next(name for name in words if name in number)
    return f"must be {words[name]} {number[name]}"


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) and math.isfinite(value) else str(value)


# --- train / eval ------------------------------------------------------------------------------------------

# The recipes by name (`--preset`). The authors' released recipe: five hidden layers (their paper's text says four),
# raw inputs with the -999 sentinels as they are, Adam at 1e-6, batch 64, no weight decay and no early stopping.
PRESETS: dict[str, str] = {
    "default": "ours: standardised inputs with missing flags, 256-128 ReLU, Adam 2e-3, batch 128, 120 epochs",
    "paper": "the authors' recipe: 512-1024-2048-1024-512, unscaled inputs, Adam 1e-6, batch 64, 500/100 epochs",
}
PAPER = {
    "hidden": [512, 1024, 2048, 1024, 512],
    "lr": 1e-6,
    "batch_size": 64,
    "weight_decay": 0.0,
    "standardize": False,
    "patience": 0,
    "val_fraction": 0.0,
}
PAPER_EPOCHS = {"absolute": 100, "relative": 500}
# Methods whose fit takes about a second on kwan2020, so the extra fits of choosing a decision on training videos
# (learning/decisions.py) are cheap: they choose their window and rule by default; the MLP and the image baselines
# decide per frame (the paper's) unless told.
CHOOSING_METHODS = ("hgb", "logreg")
# What an artifact written before decision windows and rules existed meant by their absence: per frame.
BEFORE_DECISIONS = {"window": 1, "smoothing": None}


def default_method(preset: str) -> str:
    """The method when none is named: the paper preset is the MLP's recipe, so it means the MLP."""
    return "mlp" if preset == "paper" else TrainConfig.model_fields["method"].default


def preset_values(preset: str, representation: str) -> dict[str, Any]:
    """The settings a preset brings (the default preset's are the fields' defaults)."""
    if preset != "paper":
        return {}
    epochs = PAPER_EPOCHS["absolute" if representation.startswith("absolute") else "relative"]
    return {**PAPER, "epochs": epochs}


def decision_defaults(preset: str, method: str) -> dict[str, Any]:
    """The window and rule when none is given: chosen on training videos for the default preset's quick methods;
    per frame (as the paper) otherwise."""
    if preset == "default" and method in CHOOSING_METHODS:
        return {"window": "auto", "smoothing": "auto"}
    return dict(BEFORE_DECISIONS)


def train_defaults(given: Mapping[str, Any]) -> dict[str, Any]:
    """The one rule of the training defaults that depend on other settings, for the fields not in `given`: the
    method by the preset, the preset's recipe by the representation, the window and rule by preset and method.
    `TrainConfig` applies it to every config it is given (the command line's, a Python caller's)."""
    fields = TrainConfig.model_fields
    preset = given.get("preset", fields["preset"].default)
    representation = given.get("representation", fields["representation"].default)
    method = given.get("method", default_method(preset))
    if not isinstance(preset, str) or not isinstance(representation, str) or not isinstance(method, str):
        return {}  # the field checks say what is wrong
    found = {"method": method, **preset_values(preset, representation), **decision_defaults(preset, method)}
    return {name: value for name, value in found.items() if name not in given}


# A false start the deployed model made, marked not an offer, counts as this many ordinary negative frames: enough
# to move the boundary away from it, not so much that a few clips outweigh a store.
HARD_NEGATIVE_WEIGHT = 2.0
MAX_HARD_NEGATIVE_WEIGHT = 100.0


class TrainConfig(Strict):
    """`handover train` and `eval`: `TrainConfig()` is what `handover train FEATS -o RUN` fits. The fields a
    preset, method or representation decide are filled by `train_defaults` where not given."""

    representation: str = "geometry"
    method: str = "hgb"
    preset: Literal["default", "paper"] = Field(default="default", description="the recipe (PRESETS)")
    hidden: list[int] = [256, 128]
    lr: float = Field(default=2e-3, gt=0)
    weight_decay: float = Field(default=0.0, ge=0, le=MAX_WEIGHT_DECAY)
    batch_size: int = Field(default=128, ge=1, le=MAX_BATCH)
    epochs: int = Field(default=120, ge=1, le=MAX_EPOCHS)
    patience: int = Field(default=0, ge=0, description="early-stopping patience in epochs; 0 disables it")
    val_fraction: float = Field(
        default=0.0, ge=0, lt=1, description="part of the training split held out for early stopping"
    )
    val_split_by: Literal["frame", "video"] = Field(
        default="frame", description="the early-stopping part: random frames, or whole videos (eval by video uses this)"
    )
    standardize: bool = True
    no_object_rule: bool = Field(default=True, description="a frame with no detected object is never a handover")
    threshold: float = Field(default=0.5, gt=0, lt=1, description="P(handover) at which a frame is a handover")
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
    hard_negative_weight: float = Field(
        default=HARD_NEGATIVE_WEIGHT,
        ge=1,
        le=MAX_HARD_NEGATIVE_WEIGHT,
        description="the weight in the fit of each frame labelled 0 of a kept clip (`predict --keep-events`) "
        "trained on beside the base store; every other frame weighs 1",
    )
    window: int | str = Field(
        default="auto",
        description="a frame's probability is the mean over it and the frames before it in its video: a number of "
        'frames (1 = per frame), or seconds ("1.5s": the frames less than 1.5 s older); "auto": chosen with the '
        "decision rule on training videos (a trained model holds the choice); not given: `decision_defaults`",
    )
    smoothing: SmoothingConfig | Literal["auto"] | None = Field(
        default="auto",
        description='the decision rule `predict` and live apply unless told otherwise; "auto": chosen with the '
        "window on streams of training videos; None: per frame (the model's threshold); not given: "
        "`decision_defaults`",
    )

    false_alarms_per_hour: float | None = Field(
        default=None,
        ge=0,
        le=MAX_FALSE_ALARMS_PER_HOUR,
        description="the decision chosen is the fastest whose false alarms per hour on the inner streams stay within "
        "this; None: the lowest event cost (`learning.decisions`)",
    )

    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, data: Any) -> Any:
        return {**train_defaults(data), **data} if isinstance(data, Mapping) else data

    @classmethod
    def stored(cls, data: Any) -> TrainConfig:
        """A config an artifact holds, of any version: one from before decisions decides per frame."""
        return cls.model_validate(stored_train(data))

    @field_validator("window", mode="before")
    @classmethod
    def _window(cls, window: Any) -> int | str:
        return check_window(window)

    @field_validator("hidden")
    @classmethod
    def _layer_sizes(cls, hidden: list[int]) -> list[int]:
        if not all(size >= 1 for size in hidden):
            raise ValueError("layer sizes must be positive")
        if not all(size <= MAX_WIDTH for size in hidden):
            raise ValueError(f"layer sizes are at most {MAX_WIDTH}")
        return hidden


def stored_train(data: Any) -> Any:
    """A stored config's values with what their absence meant where its version had no decisions, its rule without
    the options it ignored (a version before the rule's own options were checked took them)."""
    if not isinstance(data, Mapping):
        return data
    stored = {**BEFORE_DECISIONS, **data}
    rule = stored["smoothing"]
    if isinstance(rule, Mapping):
        stored["smoothing"] = {name: value for name, value in rule.items() if name not in ignored_options(rule)}
    return stored


class ImageSettings(Strict):
    """`TrainConfig.extra` of an image method (`--image-option NAME=VALUE`)."""

    resolution: int = Field(default=128, ge=64, description="input side in pixels (AlexNet needs at least 64)")
    epochs: int = Field(default=10, ge=1)
    batch_size: int = Field(default=16, ge=2)
    lr: float | None = Field(default=None, gt=0, description="Adam; None: 1e-4 end to end, 1e-3 head only")
    pretrained: bool = Field(default=True, description="ImageNet weights from the hub cache; False: from scratch")
    freeze_backbone: bool = Field(default=False, description="train the last layer only, on cached features")
    augment: bool = Field(default=True, description="random resized crop (+ flip on frames) while training")
    source_size: list[int] | None = Field(
        default=None, min_length=2, max_length=2, description="[W, H] of the frames, for legacy skeleton records"
    )

    @property
    def learning_rate(self) -> float:
        if self.lr is not None:
            return self.lr
        return 1e-3 if self.freeze_backbone else 1e-4


# --- predict -----------------------------------------------------------------------------------------------


def check_window(window: Any) -> int | str:
    """A window as a config holds it: "auto", a number of frames, or seconds in the canonical spelling ("1.5s")."""
    if isinstance(window, int) and not isinstance(window, bool) and 1 <= window <= MAX_WINDOW:
        return window
    if window == "auto":
        return window
    found = SECONDS.fullmatch(window) if isinstance(window, str) else None
    if found is not None and MIN_SPAN_S <= float(found[1]) <= MAX_SPAN_S:
        return f"{float(found[1]):.3f}".rstrip("0").rstrip(".") + "s"
    raise ValueError(
        f"must be auto, a number of frames from 1 to {MAX_WINDOW}, or seconds from {MIN_SPAN_S:g}s to {MAX_SPAN_S:g}s"
    )


def window_seconds(window: int | str) -> float | None:
    """The seconds of a window given in seconds ("1.5s" -> 1.5); None for a number of frames."""
    return float(window[:-1]) if isinstance(window, str) and window.endswith("s") else None


class SmoothingConfig(Strict):
    """`none`: decision = probability >= threshold. `ema`: decision = EMA >= threshold, where
    EMA_t = alpha * p_t + (1 - alpha) * EMA_(t-1) and EMA_0 = p_0; with `ema_tau` (seconds), alpha = 1 - exp(-dt /
    tau) for the dt since the previous frame, so the same rule spans the same time at any frame rate.
    `hysteresis`: the decision turns on once p >= on has held for `min_frames` consecutive frames (or, with
    `min_duration`, for that many seconds: the time the run covers, the current frame counting for its own step
    since the frame before) and off likewise with p < off. ema and hysteresis take a frame without a detected
    object (under the no-object rule) as missing evidence, up to `missing_s` seconds after the last frame with one
    (the time covered, counted likewise): it neither moves the EMA nor starts or breaks a run, and a run in seconds
    holds its last value over it; `none` decides it per frame (0)."""

    model_config = ConfigDict(frozen=True)

    method: Literal["none", "ema", "hysteresis"] = "none"
    threshold: float = Field(default=0.5, ge=0, le=1)
    ema_alpha: float = Field(default=0.5, gt=0, le=1, description="1 means no smoothing")
    ema_tau: float | None = Field(
        default=None, gt=0, le=MAX_SPAN_S, description="seconds; replaces ema_alpha (alpha from each frame's dt)"
    )
    on: float = Field(default=0.6, ge=0, le=1)
    off: float = Field(default=0.4, ge=0, le=1)
    min_frames: int = Field(default=3, ge=1, le=MAX_WINDOW)
    min_duration: float | None = Field(
        default=None, ge=0, le=MAX_SPAN_S, description="seconds a condition must hold; replaces min_frames"
    )
    missing_s: float = Field(
        default=1.0,
        ge=0,
        le=MAX_SPAN_S,
        description="seconds without a detected object that are missing evidence (a detector's miss); longer, the "
        "object is taken as gone and those frames count (probability 0)",
    )

    @field_validator("ema_tau", "min_duration", "missing_s")
    @classmethod
    def _millisecond_spans(cls, seconds: float | None, info) -> float | None:
        if seconds is not None and 0 < seconds < MIN_SPAN_S:
            least = f"at least {MIN_SPAN_S:g}" if info.field_name == "ema_tau" else f"0 or at least {MIN_SPAN_S:g}"
            raise ValueError(f"must be {least} seconds: times are kept to the millisecond")
        return seconds

    @field_validator("off")
    @classmethod
    def _off_below_on(cls, off: float, info) -> float:
        on = info.data.get("on")
        if on is not None and off > on:
            raise ValueError(f"must not exceed the on threshold ({on})")
        return off

    @model_validator(mode="after")
    def _takes_its_own_options(self) -> SmoothingConfig:
        ignored = ignored_options(self.model_dump())
        if ignored:
            name, problem = next(iter(ignored.items()))
            details = InitErrorDetails(
                type=PydanticCustomError("value_error", "{error}", {"error": problem}),
                loc=(name,),
                input=getattr(self, name),
            )
            raise ValidationError.from_exception_data(type(self).__name__, [details])
        return self


# The rule each of SmoothingConfig's shaping fields belongs to, and the field that replaces one given beside it.
RULE_OF = {
    **dict.fromkeys(("ema_alpha", "ema_tau"), "ema"),
    **dict.fromkeys(("on", "off", "min_frames", "min_duration"), "hysteresis"),
}
REPLACED_BY = {"ema_alpha": "ema_tau", "min_frames": "min_duration"}


def ignored_options(rule: Mapping[str, Any]) -> dict[str, str]:
    """The fields of a rule (SmoothingConfig's values) its method would ignore, each with why: another rule's, or
    replaced by the field given beside it. A field at its default is taken as not given: the rule decides the same,
    and a rule's dump holds every field."""
    fields = SmoothingConfig.model_fields
    method = rule.get("method", fields["method"].default)
    given = [name for name in RULE_OF if name in rule and rule[name] != fields[name].default]
    ignored = {}
    for name in given:
        if RULE_OF[name] != method:
            ignored[name] = f"applies to --smoothing {RULE_OF[name]}, not {method}"
        elif REPLACED_BY.get(name) in given:
            ignored[name] = f"replaced by --{REPLACED_BY[name].replace('_', '-')}; give one of the two"
    return ignored


class LiveOptions(Strict):
    """`predict --camera/--source`: how stale a frame may be, how long a silent source is waited for, the output,
    the preview's port (`preview`; the older name `preview_port` is read too)."""

    model_config = ConfigDict(frozen=True)

    max_latency: float | None = Field(default=None, gt=0, description="seconds; older frames are skipped")
    stall_timeout: float = Field(
        default=5.0, gt=0, le=MAX_STALL_S, description="seconds without a frame before giving up"
    )
    events_only: bool = False
    preview: int | None = Field(
        default=None,
        ge=0,
        le=65535,
        validation_alias=AliasChoices("preview", "preview_port"),  # its name before it was the flag's
        description="the MJPEG preview's port on 127.0.0.1; 0 picks a free port",
    )


class EvalConfig(Strict):
    """`handover eval`'s protocol, the defaults the command, `stages.evaluate` and the Python API share (its fits
    take a TrainConfig; `evaluate` checks the values, its lines naming the options)."""

    splits: int | Literal["loo"] = Field(default=5, description="splits (folds by video); loo: one video out each")
    split_by: Literal["frame", "video", "paper", "both", "stream"] | None = Field(
        default=None, description="None: by frame, or what the splits file holds"
    )
    test_fraction: float = Field(default=0.2, gt=0, lt=1, description="by frame: the test share")
    jobs: int = Field(default=0, ge=0, description="processes fitting side by side; 0: one per CPU")


# --- extract (and predict's perception) ----------------------------------------------------------------------


class ExtractConfig(Strict):
    """Every option of `handover extract`; recorded in the store's `meta.config`."""

    profile: Literal["accurate", "fast", "realtime", "yolo"] = Field(
        default="accurate", description="which perception models run (perception/profiles.py)"
    )
    detector: Literal["resnet50", "mobilenet"] = "resnet50"
    objects: Literal["hand", "resnet50", "mobilenet", "yolo11n"] | None = Field(
        default=None, description="--profile realtime's objects: the hand proxy (default) or a detector"
    )
    hands: bool = Field(default=False, description="--profile realtime: MediaPipe Hands' 21 landmarks per hand too")
    detector_weights: str | None = Field(default=None, description="fine-tuned detector checkpoint")
    object_classes: list[str] = Field(default=["apple"], min_length=1, description="COCO names, or 'any'")
    object_score: float = Field(default=0.85, ge=0, le=1)
    person_score: float = Field(default=0.85, ge=0, le=1)
    face_prob: float = Field(default=0.95, ge=0, le=1)
    headpose_weights: str | None = None
    device: DeviceName = "auto"
    precision: PrecisionName = "auto"
    batch_size: int = Field(default=4, ge=1, le=1024)
    workers: int = Field(default=2, ge=0, le=64, description="threads decoding frames ahead of the models; 0 = inline")
    min_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's shorter side (800)"
    )
    max_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's longer side cap (1333)"
    )
    every: int = Field(default=1, ge=1, description="video inputs: every Nth frame")
    fps: float | None = Field(default=None, gt=0, description="video inputs: resample to this rate")
    start: float | None = Field(default=None, ge=0, description="video inputs: from this time (s)")
    end: float | None = Field(default=None, gt=0, description="video inputs: up to this time (s)")
    shard: str | None = Field(default=None, description="K/N: only the Kth of N parts of the frames, by key")


# --- finetune-detector -------------------------------------------------------------------------------------


class FinetuneConfig(Strict):
    coco: str = Field(description="COCO-format annotation file")
    images: str = Field(description="folder holding the annotation file's images")
    categories: list[str] = Field(min_length=1, description="COCO category names to detect")
    arch: Literal["resnet50", "mobilenet"] = "resnet50"
    iterations: int = Field(default=6000, ge=1, le=MAX_ITERATIONS)
    batch_size: int = Field(default=2, ge=1, le=1024)
    lr: float = Field(default=1e-4, gt=0)
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_iterations: int = Field(default=100, description="linear learning-rate warm-up")
    val_fraction: float = Field(default=0.2, ge=0, lt=1, description="part of the subset's images held out for box AP")
    min_size: int = Field(
        default=800,
        ge=MIN_DETECTOR_SIDE,
        le=MAX_DETECTOR_SIDE,
        description="shorter image side the detector resizes to",
    )
    max_size: int = Field(default=1333, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE)
    rois_per_image: int = Field(default=512, ge=1, description="proposals sampled per image for the box head's loss")
    from_scratch: bool = Field(default=False, description="random initialisation instead of the COCO weights")
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    device: DeviceName = "auto"

    @field_validator("max_size")
    @classmethod
    def _not_below_min_size(cls, max_size: int, info) -> int:
        min_size = info.data.get("min_size")
        if min_size is not None and max_size < min_size:
            raise ValueError(f"must not be below the shorter side ({min_size})")
        return max_size


def _all_configs(base: type[BaseModel] = Strict) -> dict[str, type[BaseModel]]:
    """Every Strict model by name, those defined elsewhere too (ExtractConfig): pydantic titles a ValidationError
    with its model's name."""
    found = {}
    for cls in base.__subclasses__():
        found[cls.__name__] = cls
        found.update(_all_configs(cls))
    return found
