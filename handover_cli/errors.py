"""User-facing errors: each one becomes a single stderr line and an exit code, never a traceback."""

from __future__ import annotations

from typing import Any


class HandoverError(Exception):
    """Something the user can fix. `str(err)` is the whole message shown to them."""

    exit_code = 1


class InputError(HandoverError):
    """A missing, unreadable or malformed input file or option value."""


class SchemaError(InputError):
    """An artifact that does not validate; the message names the file and the field."""


def flag_of(field: str) -> str:
    """The option a config field comes from: every option is named as the field it sets (`cli/options.py`)."""
    return "--" + field.replace("_", "-")


# ConfigError's value when the problem is not one value's (a missing field, a whole section).
NO_VALUE: Any = object()


class ConfigError(InputError):
    """A setting that does not validate (see `config.option_error`). It carries the field, the value and the
    problem; `str()` names the field, and the command line puts the field's flag in its place (`line`)."""

    def __init__(self, field: str, problem: str, value: Any = NO_VALUE):
        self.field, self.problem, self.value = field, problem, value
        super().__init__(self.line(field))

    def line(self, name: str, typed: str | None = None) -> str:
        """`name value: problem`; a number as `typed` on the command line when given (`1000001`, not the float
        `1000001.0`), a string quoted."""
        if self.value is NO_VALUE:
            return f"{name}: {self.problem}"
        shown = typed if typed is not None and not isinstance(self.value, str) else repr(self.value)
        return f"{name} {shown}: {self.problem}"


class OutputError(HandoverError):
    """An output path that cannot be written."""


class MissingWeightsError(HandoverError):
    """One or more weight files are absent; one line per file, each saying where to put it."""

    exit_code = 3

    def __init__(self, lines: list[str]):
        self.lines = list(lines)
        super().__init__("\n".join(self.lines))


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (its type name when it has none), for one-line errors."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
