"""The option values of `train` and `eval` into one validated TrainConfig (the recipes and every default are in
`handover_cli.config`), and the parser of `--hidden` (`--window`'s is `config.parse_window`)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from handover_cli.config import PRESETS, TrainConfig, ascii_digits, build
from handover_cli.errors import InputError


def make_config(
    preset: str | None = None, representation: str | None = None, method: str | None = None, **overrides: Any
) -> TrainConfig:
    """A TrainConfig of the values given; None is "not given" (the preset's, method's or field's default, by
    `config.train_defaults`)."""
    given = dict(preset=preset, representation=representation, method=method, **overrides)
    return given_config({name: value for name, value in given.items() if value is not None})


def given_config(given: Mapping[str, Any]) -> TrainConfig:
    """A TrainConfig of the fields `given`, None among them a value (`smoothing` None: per frame); the fields not
    given are the preset's, method's or field's default."""
    preset = given.get("preset")
    if preset is not None and preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return check_budget(build(TrainConfig, **given))


def check_budget(config: TrainConfig) -> TrainConfig:
    """`config`, if a false-alarm budget it holds has a decision to choose."""
    if config.false_alarms_per_hour is not None and "auto" not in (config.window, config.smoothing):
        raise InputError(
            f"--false-alarms-per-hour {config.false_alarms_per_hour:g}: a budget the decision is chosen within; "
            "leave --window or --smoothing at auto (the default for hgb and logreg)"
        )
    return config


def parse_hidden(text: str | None) -> list[int] | None:
    """ "128,64" -> [128, 64]; "" -> [] (logistic regression); None stays None (the preset's)."""
    if text is None:
        return None
    parts = [part.strip() for part in text.split(",") if part.strip()]
    if not all(ascii_digits(part) and int(part) > 0 for part in parts):
        raise InputError(f"--hidden {text!r}: give layer sizes as comma-separated positive integers, e.g. 128,64")
    return [int(part) for part in parts]


def expand_choices(
    values: Iterable[str], choices: Sequence[str], what: str, resolve: Callable[[str], str] | None = None
) -> list[str]:
    """Repeatable, comma-separated option values with `all` (every one of `choices`), in order, once each; each
    checked against `choices`, or given to `resolve` (its canonical name, or InputError) where there is one."""
    chosen: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            names = list(choices) if name == "all" else [name]
            for item in names:
                if resolve is not None:
                    item = resolve(item)
                elif item not in choices:
                    raise InputError(f"unknown {what} {item!r}; choose from {', '.join(choices)}, all")
                if item not in chosen:
                    chosen.append(item)
    if not chosen:
        raise InputError(f"no {what} given; choose from {', '.join(choices)}, all")
    return chosen
