"""Training recipes by name, and the option values that override them, into one validated TrainConfig."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from handover_cli.config import SECONDS, TrainConfig, ascii_digits, build
from handover_cli.errors import InputError
from handover_cli.learning.catalog import DEFAULT_METHOD, DEFAULT_REPRESENTATION
from handover_cli.learning.decisions import decision_defaults

# The authors' released recipe: five hidden layers (their paper's text says four), raw inputs with the −999
# sentinels as they are, Adam at 1e-6, batch 64, no weight decay and no early stopping.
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

PRESETS: dict[str, str] = {
    "default": "ours: standardised inputs with missing flags, 256-128 ReLU, Adam 2e-3, batch 128, 120 epochs",
    "paper": "the authors' recipe: 512-1024-2048-1024-512, unscaled inputs, Adam 1e-6, batch 64, 500/100 epochs",
}


def preset_values(preset: str, representation: str) -> dict[str, Any]:
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    if preset == "default":
        return {}
    epochs = PAPER_EPOCHS["absolute" if representation.startswith("absolute") else "relative"]
    return {**PAPER, "epochs": epochs}


def default_method(preset: str) -> str:
    """The method when none is named: the paper preset is the MLP's recipe, so it means the MLP."""
    return "mlp" if preset == "paper" else DEFAULT_METHOD


def make_config(
    preset: str = "default", representation: str = DEFAULT_REPRESENTATION, method: str | None = None, **overrides: Any
) -> TrainConfig:
    """The preset's TrainConfig for this representation and method (None: `default_method`); overrides that are
    None are ignored."""
    method = method or default_method(preset)
    given = {name: value for name, value in overrides.items() if value is not None}
    return build(
        TrainConfig,
        **{**decision_defaults(preset, method), **preset_values(preset, representation), **given},
        representation=representation,
        method=method,
        preset=preset,
    )


def parse_hidden(text: str | None) -> list[int] | None:
    """ "128,64" -> [128, 64]; "" -> [] (logistic regression); None stays None (the preset's)."""
    if text is None:
        return None
    parts = [part.strip() for part in text.split(",") if part.strip()]
    if not all(ascii_digits(part) and int(part) > 0 for part in parts):
        raise InputError(f"--hidden {text!r}: give layer sizes as comma-separated positive integers, e.g. 128,64")
    return [int(part) for part in parts]


def parse_window(text: str | None) -> int | str | None:
    """ "auto" stays; "10" -> 10 frames; "1.5s" -> "1.5s" (seconds); None stays None (the preset's). ASCII digits
    only: "²" is not a number of frames."""
    if text is None:
        return None
    value = text.strip()
    if value == "auto":
        return "auto"
    if ascii_digits(value):
        return int(value)
    if SECONDS.fullmatch(value):
        return value
    raise InputError(f"--window {text!r}: give a number of frames (1 = per frame), seconds such as 1.5s, or auto")


def expand_choices(values: Iterable[str], choices: Sequence[str], what: str) -> list[str]:
    """Repeatable, comma-separated option values with `all`, checked against `choices`, in order, once each."""
    chosen: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            names = list(choices) if name == "all" else [name]
            for item in names:
                if item not in choices:
                    raise InputError(f"unknown {what} {item!r}; choose from {', '.join(choices)}, all")
                if item not in chosen:
                    chosen.append(item)
    if not chosen:
        raise InputError(f"no {what} given; choose from {', '.join(choices)}, all")
    return chosen
