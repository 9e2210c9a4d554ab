"""User-facing errors: each one becomes a single stderr line and an exit code, never a traceback."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pydantic import ValidationError


class HandoverError(Exception):
    """Something the user can fix. `str(err)` is the whole message shown to them."""

    exit_code = 1


class InputError(HandoverError):
    """A missing, unreadable or malformed input file or option value."""


class SchemaError(InputError):
    """An artifact that does not validate; the message names the file and the field."""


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


def option_error(err: ValidationError, renames: dict[str, str] | None = None) -> InputError:
    """A pydantic ValidationError of a config built from command-line values -> one line naming the option."""
    first = err.errors()[0]
    name = str(first["loc"][0]) if first["loc"] else "option"
    option = (renames or {}).get(name, "--" + name.replace("_", "-"))
    got = f" (got {first['input']!r})" if "input" in first and not isinstance(first["input"], dict) else ""
    return InputError(f"{option}: {first['msg']}{got}")
