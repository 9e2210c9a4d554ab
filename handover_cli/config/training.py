"""`train` and `eval`: `TrainConfig` (what a fit is; `TrainConfig()` is what `handover train FEATS` fits), the
recipes (`PRESETS`) and `train_defaults`, the one rule of the defaults that depend on other settings, `EvalConfig`
(eval's protocol) and `ImageSettings` (an image baseline's `--image-option`s)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ModelWrapValidatorHandler, field_validator, model_validator

from handover_cli.config.decision import SmoothingConfig, check_window, ignored_options
from handover_cli.config.strict import DEFAULT_FRAME_RATE, MAX_SEED, Strict, paths_as_given
from handover_cli.devices import DeviceName

# Upper bounds of the numeric options, far beyond any useful value: past them a run never ends or cannot allocate.
MAX_EPOCHS = 1_000_000
MAX_BATCH = 1_000_000
MAX_WIDTH = 65_536
# Splits (folds) of one eval: a fold per video of the largest store anyone labels.
MAX_SPLITS = 1000
# Adam's weight decay: past 1 it only shrinks the weights to 0, and past float32's range (3.4e38) the loss is NaN.
MAX_WEIGHT_DECAY = 1000.0
# A false-alarm budget above one a second is no budget.
MAX_FALSE_ALARMS_PER_HOUR = 3600.0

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

    @model_validator(mode="wrap")
    @classmethod
    def _defaults(cls, data: Any, handler: ModelWrapValidatorHandler[TrainConfig]) -> TrainConfig:
        if not isinstance(data, Mapping):
            return handler(data)
        config = handler({**train_defaults(data), **data})
        # what was given, not the defaults it brought: `eval` fits each method with the settings given only
        config.__pydantic_fields_set__ = set(data) & set(cls.model_fields)
        return config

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


class EvalConfig(Strict):
    """`handover eval`'s protocol, its defaults and bounds, which the command, `stages.evaluate` and the Python API
    share: `evaluate` validates its options through it (its fits take a TrainConfig)."""

    splits: Annotated[int, Field(ge=1, le=MAX_SPLITS)] | Literal["loo"] = Field(
        default=5, description="splits (folds by video); loo: one video out each"
    )
    split_by: Literal["frame", "video", "paper", "both", "stream"] | None = Field(
        default=None, description="None: by frame, or what the splits file holds"
    )
    test_fraction: float = Field(default=0.2, gt=0, lt=1, description="by frame: the test share")
    jobs: int = Field(default=0, ge=0, description="processes fitting side by side; 0: one per CPU")
    seed: int = Field(
        default=TrainConfig.model_fields["seed"].default, ge=0, le=MAX_SEED, description="the splits' and every fit's"
    )


@dataclass(frozen=True)
class EvalOptions:
    """`handover eval`'s protocol options, named as the command's and held as given: the CLI and the API build
    it, `stages.evaluate` takes it and validates it through `EvalConfig` (the defaults and bounds) before the store
    is read. `seed` None: not given, `EvalConfig`'s (`--seeds` refuses a seed given)."""

    representation: Sequence[str] = (TrainConfig.model_fields["representation"].default,)
    method: Sequence[str] = ()
    split_by: str | None = EvalConfig.model_fields["split_by"].default
    splits: int | str = EvalConfig.model_fields["splits"].default
    seed: int | None = None
    test_fraction: float = EvalConfig.model_fields["test_fraction"].default
    preset: str = "default"
    splits_file: Path | None = None
    frame_rate: float = DEFAULT_FRAME_RATE
    jobs: int = EvalConfig.model_fields["jobs"].default

    def __post_init__(self) -> None:
        for name in ("representation", "method"):  # one name is a list of one, not of its letters
            if isinstance(getattr(self, name), str):
                object.__setattr__(self, name, [getattr(self, name)])
        paths_as_given(self, "splits_file")
