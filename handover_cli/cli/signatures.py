"""How the option groups of `options` become commands' parameters: `groups` puts a fragment's parameters into each
command that takes it and hands the command the group's values as one dict; `given_options`, the options given
on the command line (the others keep their defaults, or a profile's value); `default_of`, a config field's
default, the one place it is written; `shown`, a value in help as a user types it, and `fit_help`, a help text
stating a training default."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from collections.abc import Callable
from typing import Any

import typer


def given_options(ctx: typer.Context) -> set[str]:
    """The parameters given on the command line (the others keep their defaults, or a profile's value)."""
    # typer vendors its own click: compare the source's name, not the enum
    return {name for name in ctx.params if getattr(ctx.get_parameter_source(name), "name", "DEFAULT") != "DEFAULT"}


def groups(**fragments: Callable) -> Callable:
    """Put each fragment's parameters in place of the command's parameter of the same name, for typer to read (it
    reads `inspect.signature`); the command gets that group's values as one dict under the name."""

    def decorate(func: Callable) -> Callable:
        parameters, members = [], {}
        for parameter in _parameters(func):
            if parameter.name in fragments:
                group = _parameters(fragments[parameter.name])
                members[parameter.name] = [member.name for member in group]
                parameters += group
            else:
                parameters.append(parameter)

        @functools.wraps(func)
        def command(**values: Any):
            for name, names in members.items():
                values[name] = {member: values.pop(member) for member in names}
            return func(**values)

        command.__signature__ = inspect.Signature(parameters)
        command.__annotations__ = {parameter.name: parameter.annotation for parameter in parameters}
        return command

    return decorate


def _parameters(func: Callable) -> list[inspect.Parameter]:
    """`func`'s parameters with their annotations evaluated, keyword-only (typer passes every value by name)."""
    hints = typing.get_type_hints(func, include_extras=True)
    return [
        parameter.replace(annotation=hints.get(parameter.name, parameter.annotation), kind=parameter.KEYWORD_ONLY)
        for parameter in inspect.signature(func).parameters.values()
    ]


def default_of(model, name: str):
    """A config model's (or options dataclass's) default for a field: the one place it is written."""
    if dataclasses.is_dataclass(model):
        return next(field.default for field in dataclasses.fields(model) if field.name == name)
    return model.model_fields[name].default


def shown(value) -> str:
    """A value as a user types it: `2e-3`, `0`, `256,128`, `on`."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, list):
        return ",".join(map(str, value))
    if isinstance(value, float) and 0 < abs(value) < 0.01:
        return f"{value:.0e}".replace("e-0", "e-")
    return f"{value:g}" if isinstance(value, float) else str(value)


def fit_help(text: str, name: str, *paper) -> str:
    """`text` with, for its `{}`s, TrainConfig's default for `name` and then the paper preset's values."""
    from handover_cli.config import TrainConfig

    return text.format(shown(default_of(TrainConfig, name)), *map(shown, paper))
