"""The documentation's two generated reference pages, as Markdown: the command line (walked from the typer app,
so every command, alias and option is there as the code defines it) and the artifacts (rendered from the pydantic
schemas' JSON Schema). `docs/hooks.py` adds both pages to every MkDocs build; nothing here is copied by hand.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from itertools import cycle
from typing import Any

import typer.main
from pydantic import BaseModel
from rich.text import Text

from handover_cli import schemas
from handover_cli.cli import app

CLI_PAGE = "reference/cli.md"
ARTIFACTS_PAGE = "reference/artifacts.md"

# Every artifact a command writes, with its file and its writer; the test checks that none is missing.
ARTIFACTS: tuple[tuple[type[BaseModel], str], ...] = (
    (schemas.FramesManifest, "`FRAMES_DIR/frames.json`, written by `handover slice`"),
    (schemas.FeatureStore, "`feats.json`, written by `handover extract` (labels set by `handover label`)"),
    (
        schemas.LabelsAudit,
        "`FEATS.labels.json` beside the store `FEATS` (`FRAMES_DIR/labels.json` for a frames folder), the label "
        "journal written by `handover label`",
    ),
    (schemas.RunConfig, "`RUN_DIR/config.json`, written by `handover train`"),
    (schemas.TrainMetrics, "`RUN_DIR/metrics.json`, written by `handover train`"),
    (schemas.SplitsFile, "`RUN_DIR/splits.json`, written by `handover eval` (reused with `--splits-file`)"),
    (schemas.Metrics, "`RUN_DIR/metrics.json`, written by `handover eval`"),
    (schemas.PredictionLine, "one JSON line per frame, written by `handover predict`"),
    (schemas.OnsetEvent, "a JSON line with an `event` field, written by `handover predict`"),
    (schemas.DetectorRunConfig, "`RUN_DIR/config.json`, written by `handover finetune-detector`"),
    (schemas.DetectorMetrics, "`RUN_DIR/metrics.json`, written by `handover finetune-detector`"),
    (
        schemas.CheckpointHeader,
        "`RUN_DIR/model.pt` (a `torch.save` dict, not JSON): the entries every method's checkpoint holds besides "
        "its weights, checked on load",
    ),
)


def cell(text: Any) -> str:
    """One Markdown table cell: a single line, pipes escaped outside code spans (inside them a table takes them as
    they are, and an escape would show)."""
    parts = " ".join(str(text).split()).split("`")
    return "`".join(part if inside else part.replace("|", "\\|") for part, inside in zip(parts, cycle((False, True))))


def plain(help_text: str | None) -> str:
    """Help as the terminal shows it, without rich markup."""
    return Text.from_markup(help_text or "").plain.strip()


# --- the command line --------------------------------------------------------------------------------


def walk(command, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(name path, click command) for `command` and every command below it, depth first, in registration order."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from walk(sub, (*path, name))


def root_command():
    return typer.main.get_command(app)


def visible_params(command) -> list:
    return [param for param in command.params if not getattr(param, "hidden", False)]


def _default(param) -> str:
    if param.required:
        return "required"
    default = param.default
    if default is None or default == [] or default == ():
        return ""
    if isinstance(default, list | tuple):
        return ", ".join(f"`{value}`" for value in default)
    return f"`{default}`"


def _name(param, context: typer.Context) -> str:
    """The argument or option as `--help` shows it (`-o, --output RUN_DIR`, `--coco <path>`)."""
    return f"`{param.get_help_record(context)[0]}`"


def _usage(path: tuple[str, ...], command) -> str:
    pieces = ["[OPTIONS]" if any(p.param_type_name == "option" for p in command.params) else ""]
    for param in command.params:
        if param.param_type_name == "argument":
            metavar = param.metavar or param.name.upper()
            metavar += "..." if param.nargs == -1 else ""
            pieces.append(metavar if param.required else f"[{metavar}]")
    if getattr(command, "commands", None):
        pieces.append("COMMAND [ARGS]...")
    return " ".join(["handover", *path, *(piece for piece in pieces if piece)])


def _command_section(path: tuple[str, ...], command) -> list[str]:
    title = " ".join(["handover", *path])
    lines = [f"{'##' if len(path) <= 1 else '###'} `{title}`", ""]
    lines += [plain(command.help), "", "```text", _usage(path, command), "```", ""]
    params = visible_params(command)
    context = typer.Context(command, info_name=title)
    if params:
        lines += ["| argument / option | help | default |", "| --- | --- | --- |"]
        for param in params:
            help_text = plain(getattr(param, "help", None))
            if getattr(param, "multiple", False):
                help_text += " (repeatable)"
            lines.append(f"| {cell(_name(param, context))} | {cell(help_text)} | {cell(_default(param))} |")
        lines.append("")
    subcommands = getattr(command, "commands", {})
    if subcommands:
        lines += ["Commands: " + ", ".join(f"`{name}`" for name in subcommands) + ".", ""]
    return lines


def cli_markdown() -> str:
    """The CLI reference page: every command, alias and sub-command with its usage, arguments and options."""
    lines = [
        "# CLI reference",
        "",
        "Generated from the typer app (`handover_cli.cli.app`) on every docs build; `handover COMMAND --help` "
        "prints the same.",
        "",
    ]
    commands = list(walk(root_command()))
    for path, command in commands:
        if path:
            lines.append("")
        lines += _command_section(path, command)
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
        row = [f"`{name}`", type_text(field), _field_default(name, field, required), field.get("description", "")]
        lines.append("| " + " | ".join(cell(value) for value in row) + " |")
    return [*lines, ""]


def artifacts_markdown() -> str:
    """The artifact reference page: per artifact its file, writer and fields; then every nested type once."""
    lines = [
        "# Artifact reference",
        "",
        "Generated from the pydantic schemas in `handover_cli/schemas/` (their JSON Schema) on every docs build. "
        "Every JSON artifact carries `schema_version`, `kind` and `meta`; unknown fields are refused on load "
        '(`extra="forbid"`), every number is a plain finite float and an empty list is `[]`.',
        "",
    ]
    definitions: dict[str, dict] = {}
    for model, where in ARTIFACTS:
        schema = model.model_json_schema()
        definitions.update(schema.get("$defs", {}))
        lines += [f"## {model.__name__}", "", f"{where}.", ""]
        if model.__doc__ and model.__doc__ != BaseModel.__doc__:
            lines += [" ".join(model.__doc__.split()), ""]
        lines += _fields_table(schema)
    lines += ["## Nested types", ""]
    for name in sorted(definitions):
        schema = definitions[name]
        lines += [f"### {name}", ""]
        if "description" in schema:
            lines += [" ".join(schema["description"].split()), ""]
        lines += _fields_table(schema)
    return "\n".join(lines).rstrip() + "\n"


PAGES = {CLI_PAGE: cli_markdown, ARTIFACTS_PAGE: artifacts_markdown}
