"""The decision a model carries and `predict` applies: its window (`parse_window`, `check_window`, `window_seconds`)
and its rule
(`SmoothingConfig`, the options a rule ignores, `decision_rule`: the one way the command line and the Python API
build a rule from its method and shape)."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from handover_cli.config.strict import Strict, ascii_digits, build
from handover_cli.errors import ConfigError

# Windows and hysteresis's run in frames.
MAX_WINDOW = 1000
# Windows, hysteresis's minimum duration and the EMA's time constant in seconds: at most 10 minutes, at least 1 ms
# (their resolution: "1.5s" keeps three decimals).
MIN_SPAN_S, MAX_SPAN_S = 0.001, 600.0
SECONDS = re.compile(r"([0-9]+(?:\.[0-9]+)?)s", re.ASCII)
WINDOW_SPANS = (
    f"must be auto, a number of frames from 1 to {MAX_WINDOW}, or seconds from {MIN_SPAN_S:g}s to {MAX_SPAN_S:g}s"
)
WINDOW_SPELLING = "give a number of frames (1 = per frame), seconds such as 1.5s, or auto"


def spelled_window(text: str) -> int | float | str | None:
    """The one reading of a window's spelling: "auto", a number of frames ("10" -> 10), seconds ("1.5s" -> 1.5),
    or None for text that spells none of them. ASCII digits only: "²" is not a number of frames."""
    if text == "auto":
        return text
    if ascii_digits(text):
        return int(text)
    found = SECONDS.fullmatch(text)
    return float(found[1]) if found is not None else None


def parse_window(text: str) -> int | str:
    """A window as typed (`--window`, blanks around it ignored) as a config takes it: "auto", 10 (frames) or
    "1.5s"; its range is the config's to check (`check_window`), so a window out of range reads the same from
    every front door."""
    value = text.strip()
    window = spelled_window(value)
    if window is None:
        raise ConfigError("window", WINDOW_SPELLING, text)
    return value if isinstance(window, float) else window


def check_window(window: Any) -> int | str:
    """A window as a config holds it: "auto", a number of frames, or seconds in the canonical spelling ("1.5s")."""
    if isinstance(window, int) and not isinstance(window, bool) and 1 <= window <= MAX_WINDOW:
        return window
    spelled = spelled_window(window) if isinstance(window, str) else None
    if spelled == "auto":
        return spelled
    if isinstance(spelled, float) and MIN_SPAN_S <= spelled <= MAX_SPAN_S:
        text = repr(spelled)  # the shortest that reads back as the same float: 0.0011s stays 0.0011s
        return (text[:-2] if text.endswith(".0") else text) + "s"
    raise ValueError(WINDOW_SPANS)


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


class UnshapedRule(ConfigError):
    """A rule's shape (`ema_tau`, `min_frames`, ...) given without a rule to shape; each front door words how to
    name one (`--smoothing ema`, `smoothing='ema'`)."""


def decision_rule(
    smoothing: SmoothingConfig | Mapping[str, Any] | str | None, shape: Mapping[str, Any], auto: bool
) -> SmoothingConfig | str | None:
    """The decision rule `smoothing` names (a SmoothingConfig, its fields, or a method name: "hysteresis") shaped
    by `shape`, the rule's fields given on their own (`--ema-tau`); None (the model's rule, or the default) and,
    with `auto` (train and eval), "auto" (chosen in the fit) stay as they are, and a shape beside them is refused.
    The one way the command line and the Python API build a rule."""
    if smoothing is None or (auto and smoothing == "auto"):
        if shape:
            name = next(iter(shape))
            raise UnshapedRule(name, "shapes a rule; give a rule (ema or hysteresis) with it", shape[name])
        return smoothing
    if isinstance(smoothing, SmoothingConfig):
        if not shape:
            return smoothing
        fields = smoothing.model_dump(exclude_unset=True)
    else:
        fields = {"method": smoothing} if isinstance(smoothing, str) else dict(smoothing)
    return build(SmoothingConfig, **{**fields, **shape})
