"""What every API function shares: its arguments checked, strictly, against the types declared where they go, and
the reporter `progress` chooses."""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, create_model

from handover_cli.config import option_error
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import ConfigError

PathLike = str | Path
# pydantic's lax mode takes "2" and 2.0 for a whole number and "no" for True; the API takes what is declared.
STRICTLY = ConfigDict(strict=True, arbitrary_types_allowed=True)


def reporter_of(progress: bool) -> Reporter:
    return Reporter() if progress else QUIET


@functools.cache
def _declared(declaration: Any, names: frozenset[str]) -> type[BaseModel]:
    """A strict model of the fields or parameters `names` of a config model, dataclass or function, typed as it
    annotates them (in its module's names); the value constraints stay with the declaration itself."""
    annotations = inspect.get_annotations(declaration)
    fields: Any = {name: (annotations[name], None) for name in names}
    return create_model(declaration.__name__, __config__=STRICTLY, __module__=declaration.__module__, **fields)


def check(values: Mapping[str, Any], declaration: Any) -> None:
    """The `values` that `declaration` declares checked against their declared types, strictly; a wrong type is the
    `ConfigError` naming the setting."""
    annotations = inspect.get_annotations(declaration)
    names = [name for name in values if name in annotations and name != "return"]
    model = _declared(declaration, frozenset(names))
    for name in names:
        try:
            value = getattr(model.model_validate({name: values[name]}), name)
            if isinstance(value, Iterator):  # pydantic checks an Iterable's items as they are read
                list(value)
        except ValidationError as err:
            error = option_error(err)
            raise ConfigError(name, error.problem, error.value) from None
        if isinstance(value, BaseModel) and not isinstance(values[name], BaseModel):  # strict still builds one
            raise ConfigError(name, f"Input should be an instance of {type(value).__name__}")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):  # pydantic takes one's fields unread
            check({field.name: getattr(value, field.name) for field in dataclasses.fields(value)}, type(value))


def typed(function):
    """`function` with its named arguments checked against its own annotations (`check`) before it runs."""
    signature = inspect.signature(function)
    named = [name for name, param in signature.parameters.items() if param.kind != param.VAR_KEYWORD]

    @functools.wraps(function)
    def checked(*args, **kwargs):
        arguments = signature.bind_partial(*args, **kwargs).arguments
        check({name: arguments[name] for name in named if name in arguments}, function)
        return function(*args, **kwargs)

    return checked


def as_paths(inputs: PathLike | Sequence[PathLike]) -> list[Path]:
    """One path or many, as a list of paths."""
    return [Path(inputs)] if isinstance(inputs, str | Path) else [Path(path) for path in inputs]
