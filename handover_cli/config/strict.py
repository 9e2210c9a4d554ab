"""What every config and artifact is built on: `Strict` (no unknown field, no NaN), the bounds several of them
share, and the one translation of a validation error into words (`option_error`: field, value, problem, ranges
worded from the field's declared bounds)."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import annotated_types
from pydantic import BaseModel, ConfigDict, ValidationError

from handover_cli.errors import NO_VALUE, ConfigError

# Seeds numpy and torch both take.
MAX_SEED = 2**32 - 1
# Frame rates (--frame-rate, a frames manifest's fps, a video's): one frame in 1000 s to beyond any camera; below,
# a frame's time (frame number / rate) overflows to infinity.
MIN_FRAME_RATE, MAX_FRAME_RATE = 0.001, 10_000.0
# The legacy kwan2020 store numbers frames of 30-fps videos (0, 10, 20, ...: every tenth frame).
DEFAULT_FRAME_RATE = 30.0
# A frame's time_s, about 31 years: a float still resolves a microsecond there, and times added end to end (the
# stream protocol splices videos) stay finite.
MAX_TIME_S = 1e9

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


def paths_as_given(options: Any, *names: str) -> None:
    """A frozen dataclass's path fields given as text made paths, as every path the API takes may be."""
    for name in names:
        if isinstance(getattr(options, name), str):
            object.__setattr__(options, name, Path(getattr(options, name)))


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


def _all_configs(base: type[BaseModel] = Strict) -> dict[str, type[BaseModel]]:
    """Every Strict model by name, those defined elsewhere too (ExtractConfig): pydantic titles a ValidationError
    with its model's name."""
    found = {}
    for cls in base.__subclasses__():
        found[cls.__name__] = cls
        found.update(_all_configs(cls))
    return found
