"""The documentation's two generated reference pages, as Markdown: the command line (walked from the typer app,
so every command, alias and option is there as the code defines it; help escaped so it shows as the terminal
prints it) and the artifacts (every model written to disk or stdout, rendered from its JSON Schema).
`docs/hooks.py` adds both pages to every MkDocs build; nothing here is copied by hand.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Iterator
from itertools import cycle
from typing import Any

import typer.main
from pydantic import BaseModel
from rich.text import Text

from handover_cli import schemas
from handover_cli.cli import app
from handover_cli.config import ImageSettings
from handover_cli.stages.extract import ExtractConfig, ExtractSummary, MergeSummary

CLI_PAGE = "reference/cli.md"
ARTIFACTS_PAGE = "reference/artifacts.md"

# Every model a command writes to disk or stdout, with its file and its writer; `tests/test_docs.py` walks the
# package for pydantic models and fails on one that is neither here, nor nested in one of these, nor declared there
# as never written.
ARTIFACTS: tuple[tuple[type[BaseModel], str], ...] = (
    (schemas.FramesManifest, "`FRAMES_DIR/frames.json`, written by `handover slice`"),
    (schemas.FeatureStore, "`feats.json`, written by `handover extract` (labels set by `handover label`)"),
    (
        ExtractConfig,
        "`feats.json`'s `meta.config`: the settings `handover extract` ran with, and beside them "
        "`resolved_device`, `resolved_precision` and, for a `--shard` part, `shard_of`",
    ),
    (ExtractSummary, "the one JSON line `handover extract` prints on stdout"),
    (MergeSummary, "the one JSON line `handover merge` prints on stdout"),
    (
        schemas.LabelsAudit,
        "`FEATS.labels.json` beside the store `FEATS` (`FRAMES_DIR/labels.json` for a frames folder), the label "
        "journal written by `handover label`",
    ),
    (schemas.RunConfig, "`RUN_DIR/config.json`, written by `handover train`"),
    (ImageSettings, "`RUN_DIR/config.json`'s `train.extra` for an image method (the `--image-option` settings given)"),
    (schemas.TrainMetrics, "`RUN_DIR/metrics.json`, written by `handover train`"),
    (schemas.SplitsFile, "`RUN_DIR/splits.json`, written by `handover eval` (reused with `--splits-file`)"),
    (schemas.Metrics, "`RUN_DIR/metrics.json`, written by `handover eval`"),
    (schemas.PredictionLine, "one JSON line per frame, written by `handover predict`"),
    (schemas.OnsetEvent, "a JSON line with an `event` field, written by `handover predict`"),
    (schemas.LivePredictionLine, "one JSON line per frame, written by `handover predict --camera/--source`"),
    (schemas.LiveOnsetEvent, "a JSON line with an `event` field, written by `handover predict --camera/--source`"),
    (schemas.DetectorRunConfig, "`RUN_DIR/config.json`, written by `handover finetune-detector`"),
    (schemas.DetectorMetrics, "`RUN_DIR/metrics.json`, written by `handover finetune-detector`"),
    (
        schemas.CheckpointHeader,
        "`RUN_DIR/model.pt` (a `torch.save` dict, not JSON): the entries every method's checkpoint holds besides "
        "its weights, checked on load",
    ),
)


# What a cell without a value shows (no default, no description): an empty cell reads as a rendering fault.
NO_VALUE = "—"

# Characters Markdown or HTML would act on in plain text; code spans keep theirs.
_SPECIAL = {char: f"\\{char}" for char in "\\*_[]"} | {"&": "&amp;", "<": "&lt;", ">": "&gt;"}


def _outside_code(text: str, change) -> str:
    """`text` with `change` applied to the parts outside its `code spans`."""
    parts = text.split("`")
    return "`".join(change(part) if not inside else part for part, inside in zip(parts, cycle((False, True))))


def escape(text: str) -> str:
    """Plain text (help, a docstring) as Markdown that shows it as written: `<video>` stays text, `*` and `_` make
    no emphasis; `code spans` stay code, as help texts use them."""
    return _outside_code(text, lambda part: "".join(_SPECIAL.get(char, char) for char in part))


def cell(text: Any) -> str:
    """One Markdown table cell: a single line, pipes escaped outside code spans (inside them a table takes them as
    they are, and an escape would show), `NO_VALUE` when empty."""
    line = " ".join(str(text).split())
    return _outside_code(line, lambda part: part.replace("|", "\\|")) if line else NO_VALUE


def plain(help_text: str | None) -> str:
    """Help as the terminal shows it, without rich markup."""
    return Text.from_markup(help_text or "").plain.strip()


# --- the command line --------------------------------------------------------------------------------


def walk(command, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(name path, click command) for `command` and every command below it, depth first, in registration order;
    a hidden one (a deprecated or retired name, `cli.main.command`) is not shown to users, nor here."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        if not sub.hidden:
            yield from walk(sub, (*path, name))


def root_command():
    return typer.main.get_command(app)


def visible_params(command) -> list:
    return [param for param in command.params if not getattr(param, "hidden", False)]


def panels(command) -> list[tuple[str, list]]:
    """The command's visible arguments and options by help panel, in the order `--help` prints them (typer's
    rich help): Arguments, the other arguments' panels, Options, the other options' panels."""
    found: dict[tuple[bool, str], list] = {}
    for param in visible_params(command):
        option = param.param_type_name == "option"
        title = getattr(param, "rich_help_panel", None) or ("Options" if option else "Arguments")
        found.setdefault((option, title), []).append(param)
    order = sorted(found, key=lambda key: (key[0], key[1] != ("Options" if key[0] else "Arguments")))
    return [(title, found[option, title]) for option, title in order]


def aliases(commands: dict[tuple[str, ...], Any]) -> dict[tuple[str, ...], tuple[str, ...]]:
    """Alias path -> its command's path: the commands that run the same function as one registered before them
    (`cli.main.command` registers a command, then its aliases)."""
    first: dict[Any, tuple[str, ...]] = {}
    found = {}
    for path, command in commands.items():
        if getattr(command, "commands", None) is not None or command.callback is None:
            continue
        function = inspect.unwrap(command.callback)
        found.update({path: first[function]} if function in first else {})
        first.setdefault(function, path)
    return found


def help_text(param) -> str:
    """An argument's or option's help as the terminal shows it, "(repeatable)" added where it does not say so."""
    text = plain(getattr(param, "help", None))
    if getattr(param, "multiple", False) and "repeatable" not in text:
        text += " (repeatable)"
    return text


def default_text(param) -> str:
    """The default as a user would type it: a flag pair's default is the flag it stands for (`--features`), a
    lone flag's nothing (off) or its name; a list its values."""
    if param.required:
        return "required"
    default = param.default
    if getattr(param, "is_flag", False) and isinstance(default, bool):
        chosen = param.opts if default else param.secondary_opts
        return f"`{max(chosen, key=len)}`" if chosen else NO_VALUE
    if default is None or default == [] or default == ():
        return NO_VALUE
    if isinstance(default, list | tuple):
        return ", ".join(f"`{value}`" for value in default)
    return f"`{default}`"


def argument_metavar(param) -> str:
    """An argument as the usage line names it: its metavar, with `...` when it takes several."""
    return (param.metavar or param.name.upper()) + ("..." if param.nargs != 1 else "")


def _name(param, context: typer.Context) -> str:
    """The argument or option as `--help` names it (`-o, --output RUN_DIR`, `INPUT...`)."""
    if param.param_type_name == "argument":
        return f"`{argument_metavar(param)}`"
    return f"`{param.get_help_record(context)[0]}`"


def _usage(path: tuple[str, ...], command) -> str:
    pieces = ["[OPTIONS]" if any(p.param_type_name == "option" for p in command.params) else ""]
    for param in command.params:
        if param.param_type_name == "argument":
            metavar = argument_metavar(param)
            pieces.append(metavar if param.required else f"[{metavar}]")
    if getattr(command, "commands", None):
        pieces.append("COMMAND [ARGS]...")
    return " ".join(["handover", *path, *(piece for piece in pieces if piece)])


def _title(path: tuple[str, ...]) -> str:
    return " ".join(["handover", *path])


def _heading(path: tuple[str, ...]) -> str:
    return f"{'##' if len(path) <= 1 else '###'} `{_title(path)}`"


def _command_section(path: tuple[str, ...], command, alias_of: dict[tuple[str, ...], tuple[str, ...]]) -> list[str]:
    its_aliases = [alias for alias, target in alias_of.items() if target == path]
    lines = [_heading(path), "", escape(plain(command.help)), ""]
    if its_aliases:
        lines += ["Also run as " + ", ".join(f"`{_title(alias)}`" for alias in its_aliases) + ".", ""]
    lines += ["```text", _usage(path, command), "```", ""]
    context = typer.Context(command, info_name=_title(path))
    for title, params in panels(command):
        lines += [f"| {cell(escape(title))} | help | default |", "| --- | --- | --- |"]
        for param in params:
            row = (_name(param, context), escape(help_text(param)), default_text(param))
            lines.append("| " + " | ".join(cell(value) for value in row) + " |")
        lines.append("")
    subcommands = [
        name
        for name, sub in getattr(command, "commands", {}).items()
        if not sub.hidden and (*path, name) not in alias_of
    ]
    if subcommands:
        lines += ["Commands: " + ", ".join(f"`{name}`" for name in subcommands) + ".", ""]
    return lines


def cli_markdown() -> str:
    """The CLI reference page: every command and sub-command with its usage, and its arguments and options in a
    table per help panel (the panel's title heading its first column), as `--help` groups them; an alias is named
    under its command, with no section of its own."""
    lines = [
        "# CLI reference",
        "",
        "Generated from the typer app (`handover_cli.cli.app`) on every docs build; `handover COMMAND --help` "
        f"prints the same. A default of {NO_VALUE} means none: the option is unset unless given, and its help says "
        "what happens then. What each exit code means: [Exit codes](../index.md#exit-codes).",
        "",
    ]
    commands = dict(walk(root_command()))
    alias_of = aliases(commands)
    for path, command in commands.items():
        if path in alias_of:
            continue
        if path:
            lines.append("")
        lines += _command_section(path, command, alias_of)
    return "\n".join(lines).rstrip() + "\n"


# --- the artifacts -----------------------------------------------------------------------------------


def _ref_name(ref: str) -> str:
    return ref.rsplit("/", 1)[-1]


def type_text(schema: dict) -> str:
    """A JSON Schema type in words, nested models linked to their table."""
    if "$ref" in schema:
        name = _ref_name(schema["$ref"])
        return f"[{name}](#{name.lower()})"
    if "anyOf" in schema:
        return " or ".join(type_text(option) for option in schema["anyOf"])
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if "enum" in schema:
        return " or ".join(f"`{json.dumps(value)}`" for value in schema["enum"])
    kind = schema.get("type")
    if kind == "array":
        size = ""
        if "minItems" in schema and schema.get("minItems") == schema.get("maxItems"):
            size = f"{schema['minItems']} × "
        return f"list of {size}{type_text(schema.get('items', {}))}"
    if kind == "object":
        values = schema.get("additionalProperties")
        return f"map of string to {type_text(values)}" if isinstance(values, dict) else "object"
    bounds = [
        f"{symbol} {schema[key]}"
        for key, symbol in (("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"), ("exclusiveMaximum", "<"))
        if key in schema
    ]
    return (kind or "any") + (f" ({', '.join(bounds)})" if bounds else "")


def _field_default(name: str, field: dict, required: set[str]) -> str:
    if name in required:
        return "required"
    if "default" in field:
        return f"`{json.dumps(field['default'], ensure_ascii=False)}`"
    return "generated"


def _fields_table(schema: dict) -> list[str]:
    properties = schema.get("properties", {})
    if not properties:
        return []
    required = set(schema.get("required", []))
    lines = ["| field | type | default | description |", "| --- | --- | --- | --- |"]
    for name, field in properties.items():
        description = escape(field.get("description", ""))
        row = [f"`{name}`", type_text(field), _field_default(name, field, required), description]
        lines.append("| " + " | ".join(cell(value) for value in row) + " |")
    return [*lines, ""]


def artifacts_markdown() -> str:
    """The artifact reference page: per artifact its file, writer and fields; then every nested type once."""
    lines = [
        "# Artifact reference",
        "",
        "Generated from the pydantic models of everything the toolkit writes to disk or stdout (their JSON Schema) "
        "on every docs build. Every artifact file carries `schema_version`, `kind` and `meta`; unknown fields are "
        "refused on load "
        '(`extra="forbid"`), every number is a plain finite float and an empty list is `[]`.',
        "",
    ]
    definitions: dict[str, dict] = {}
    for model, where in ARTIFACTS:
        schema = model.model_json_schema()
        definitions.update(schema.get("$defs", {}))
        lines += [f"## {model.__name__}", "", f"{where}.", ""]
        if model.__doc__ and model.__doc__ != BaseModel.__doc__:
            lines += [escape(" ".join(model.__doc__.split())), ""]
        lines += _fields_table(schema)
    lines += ["## Nested types", ""]
    for name in sorted(definitions):
        schema = definitions[name]
        lines += [f"### {name}", ""]
        if "description" in schema:
            lines += [escape(" ".join(schema["description"].split())), ""]
        lines += _fields_table(schema)
    return "\n".join(lines).rstrip() + "\n"


PAGES = {CLI_PAGE: cli_markdown, ARTIFACTS_PAGE: artifacts_markdown}
