"""The documentation: the generated references cover the whole CLI and every artifact, the README stays a front
door, and the site builds with `mkdocs build --strict` (a broken link or anchor fails it)."""

from __future__ import annotations

import importlib
import pkgutil
import re
from collections import Counter
from pathlib import Path

import pytest
from helpers import NEEDS_MKDOCS
from pydantic import BaseModel

import handover_cli
from handover_cli.dev.reference import (
    ARTIFACTS,
    aliases,
    artifacts_markdown,
    cell,
    cli_markdown,
    escape,
    root_command,
    visible_params,
    walk,
)

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 250
# The Markdown a reader sees: every docs page, the README, and the two generated reference pages.
PAGES = {
    **{path.relative_to(ROOT).as_posix(): path.read_text(encoding="utf-8") for path in sorted(ROOT.glob("docs/*.md"))},
    "README.md": (ROOT / "README.md").read_text(encoding="utf-8"),
    "reference/cli.md": cli_markdown(),
    "reference/artifacts.md": artifacts_markdown(),
}
LIST_ITEM = re.compile(r"\s*([-*+]|\d+\.)\s")


def _section(page: str, heading: str) -> str:
    """The text under `heading` up to the next heading of the same or a higher level."""
    level = heading.split(" ")[0]
    start = page.index(f"\n{heading}\n")
    ends = [page.find(f"\n{'#' * n} ", start + 1) for n in range(1, len(level) + 1)]
    ends = [end for end in ends if end != -1]
    return page[start : min(ends) if ends else len(page)]


def test_every_command_and_every_option_is_in_the_cli_reference():
    page = cli_markdown()
    commands = dict(walk(root_command()))
    assert {" ".join(path) for path in commands} >= {"slice", "eval", "models list", "datasets fetch", ""}
    alias_of = aliases(commands)
    for path, command in commands.items():
        if path in alias_of:
            continue  # named under its command (the next test)
        heading = f"{'##' if len(path) <= 1 else '###'} `{' '.join(['handover', *path])}`"
        section = _section(page, heading)
        for param in visible_params(command):
            if param.param_type_name == "option":
                names = [*param.opts, *param.secondary_opts]
            else:
                names = [param.metavar or param.name]
            for name in names:
                assert name in section, f"{heading}: {name}"
        for name, sub in getattr(command, "commands", {}).items():
            if not sub.hidden and (*path, name) not in alias_of:
                assert f"`{name}`" in section, f"{heading}: sub-command {name}"


def test_an_alias_is_named_under_its_command_with_no_section_of_its_own():
    page = cli_markdown()
    assert aliases(dict(walk(root_command()))) == {("slice-video",): ("slice",), ("evaluate",): ("eval",)}
    assert "## `handover evaluate`" not in page
    assert "Also run as `handover evaluate`." in _section(page, "## `handover eval`")


def test_a_deprecated_or_retired_name_is_not_in_the_reference():
    page = cli_markdown()
    assert "extract-features" not in page
    assert "train-mlp" not in page


def test_the_options_are_tabled_by_help_panel_as_help_prints_them():
    section = _section(cli_markdown(), "## `handover train`")
    titles = re.findall(r"^\| (.+) \| help \| default \|$", section, re.MULTILINE)
    assert titles == ["Arguments", "Options", "Model", "Decision rule"]
    decision = section[section.index("| Decision rule |") :]
    assert "| `--window N|Ss|auto` |" in decision
    assert "`--seed N`" not in decision


def test_a_flags_default_is_the_flag_a_user_types():
    page = cli_markdown()
    assert not re.search(r"`(True|False)`", page)
    assert "| `--features / --no-features` | Include each frame's feature values. | `--features` |" in page
    assert "| `--debug` | Show tracebacks for errors. | — |" in page


def test_every_argument_and_option_that_takes_a_value_has_a_metavar():
    """typer's own name for a value is its Python type (`<path>`, `<list[Path]>`); a variadic argument's metavar
    has no `...`, which typer and the reference add themselves (else the usage reads `INPUT......`)."""
    found = []
    for path, command in walk(root_command()):
        for param in visible_params(command):
            name = f"handover {' '.join(path)} {param.opts[0]}"
            if not getattr(param, "is_flag", False) and not param.metavar:
                found.append(f"{name}: no metavar")
            elif param.param_type_name == "argument" and param.metavar.endswith("..."):
                found.append(f"{name}: metavar {param.metavar!r} ends with ...")
    assert found == []
    page = cli_markdown()
    assert "handover predict [OPTIONS] [INPUT...]\n" in page
    assert "| `INPUT...` | Frames folders" in _section(page, "## `handover extract`")
    assert not re.search(r"<(path|int|float|str|bool|list\[\w+\])>", page)


def test_an_option_added_to_the_app_appears_in_the_reference_without_a_docs_change(monkeypatch):
    import typer

    from handover_cli.dev import reference

    extra = typer.Typer()

    @extra.command()
    def probe(window: int = typer.Option(7, "--window-probe", metavar="W", help="A probe option.")) -> None:
        """Probe command."""

    monkeypatch.setattr(reference, "app", extra)
    page = reference.cli_markdown()
    assert "| `--window-probe W` | A probe option. | `7` |" in page


def test_a_pipe_in_a_table_cell_is_escaped_outside_code_only():
    assert cell("`jpg|png` one|two") == "`jpg|png` one\\|two"


def test_help_text_is_escaped_so_it_shows_as_written():
    assert escape("DIR/<video>_<frame>.jpg, `<video>` & *all* [x]") == (
        "DIR/&lt;video&gt;\\_&lt;frame&gt;.jpg, `<video>` &amp; \\*all\\* \\[x\\]"
    )
    page = cli_markdown()
    assert "| `--annotate DIR` | Draw detections and decisions: DIR/&lt;video&gt;\\_&lt;frame&gt;.jpg" in page
    assert "Download a dataset to DIR/&lt;name&gt;/ (needs the network)" in page


def synopses() -> list[tuple[str, tuple[str, ...], str]]:
    """(page, command path, block) for each full synopsis in the docs: a bash block that starts `handover COMMAND
    ARGUMENT` (a metavar, not an example's value) and goes on in indented lines (`[--option VALUE]` continued
    under the arguments)."""
    commands = dict(walk(root_command()))
    found = []
    for path in sorted(ROOT.glob("docs/*.md")):
        for block in re.findall(r"^```bash\n(.*?)^```", path.read_text(encoding="utf-8"), re.MULTILINE | re.DOTALL):
            lines = block.splitlines()
            if not (lines[0].startswith("handover ") and any(line.startswith(" ") for line in lines[1:])):
                continue
            words = lines[0].split()[1:]
            command = max((p for p in commands if tuple(words[: len(p)]) == p), key=len)
            if re.fullmatch(r"[A-Z][A-Z_]*(\.\.\.)?", words[len(command)]):  # an argument's metavar, not an example
                found.append((path.name, command, block))
    return found


def test_a_full_synopsis_names_every_option_of_its_command():
    commands = dict(walk(root_command()))
    found = synopses()
    assert {command for _, command, _ in found} >= {("slice",), ("extract",), ("label",)}
    missing = [
        f"docs/{page}: the synopsis of handover {' '.join(command)} lacks {param.opts[-1]}"
        for page, command, block in found
        for param in visible_params(commands[command])
        if param.param_type_name == "option"
        and param.name != "help"
        and not any(re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", block) for flag in param.opts)
    ]
    assert missing == []
    # and names each once (two edits adding the same option leave a twin a reader must compare)
    twice = [
        f"docs/{page}: the synopsis of handover {' '.join(command)} names {flag} {count} times"
        for page, command, block in found
        for flag, count in Counter(re.findall(r"\[(--[\w-]+)", block)).items()
        if count > 1
    ]
    assert twice == []


def _prose(text: str):
    """(line number, line) of `text` outside its fenced code blocks."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced:
            yield number, line


@pytest.mark.parametrize("name", sorted(PAGES))
def test_every_list_starts_after_a_blank_line(name):
    """Python-Markdown (MkDocs) reads a list that follows a paragraph line directly as more of that paragraph:
    one block of text with literal "- " in it."""
    lines = dict(_prose(PAGES[name]))
    found = [
        f"{name}:{number}: {line.strip()[:60]}"
        for number, line in lines.items()
        if LIST_ITEM.match(line)
        and (previous := lines.get(number - 1, ""))
        and previous.strip()
        and not LIST_ITEM.match(previous)
        and not previous.startswith((" ", "\t"))
    ]
    assert found == [], "add a blank line before each of these lists"


@pytest.mark.parametrize("name", sorted(PAGES))
def test_no_prose_reads_as_an_html_tag(name):
    """`<video>` outside a code span becomes an HTML element (an empty video box swallowing the rest of the line);
    write `&lt;video&gt;` or put it in backticks."""
    found = [
        f"{name}:{number}: {tag}"
        for number, line in _prose(PAGES[name])
        for tag in re.findall(r"</?[A-Za-z][\w-]*[^>`]*>", "".join(line.split("`")[::2]))
    ]
    assert found == []


# The package's pydantic models that are never written to disk or stdout, each with the reason; any other model
# must be in the artifact reference (listed in `ARTIFACTS`, or nested in one that is).
NEVER_WRITTEN = {
    "handover_cli.config.decision.SmoothingConfig": "predict's --smoothing settings, used and not recorded",
    "handover_cli.config.labelling.LabelOptions": "label's settings, used and not recorded (the journal holds events)",
    "handover_cli.config.perception.LiveOptions": "predict --camera/--source's settings, used and not recorded",
    "handover_cli.config.training.EvalConfig": "eval's protocol defaults; metrics.json and splits.json record it",
    "handover_cli.labels.payloads.LabelRequest": "the labeller's POST /api/labels body, read and not written",
}


def package_models() -> dict[str, type[BaseModel]]:
    """Every pydantic model the package defines, by dotted name, found by importing each of its modules."""
    found = {}
    for info in pkgutil.walk_packages(handover_cli.__path__, prefix="handover_cli."):
        if info.name != "handover_cli.__main__":
            for obj in vars(importlib.import_module(info.name)).values():
                if isinstance(obj, type) and issubclass(obj, BaseModel) and obj.__module__ == info.name:
                    found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


def test_every_model_written_to_disk_or_stdout_is_in_the_artifact_reference():
    listed = {model for model, _ in ARTIFACTS}
    nested = {name for model in listed for name in model.model_json_schema().get("$defs", {})}
    bases = {base for model in listed for base in model.__mro__[1:]}  # their fields are in the tables of these
    models = package_models()
    assert {"handover_cli.schemas.results.LivePredictionLine", "handover_cli.stages.extract.merge.MergeSummary"} <= set(
        models
    )
    missing = [
        name
        for name, model in sorted(models.items())
        if model not in listed | bases and model.__name__ not in nested and name not in NEVER_WRITTEN
    ]
    assert not missing, "\n".join(
        f"{name} is in no artifact reference table: add it to ARTIFACTS in handover_cli/dev/reference.py with the "
        "file or stream it is written to, or to NEVER_WRITTEN in tests/test_docs.py with the reason"
        for name in missing
    )
    assert not set(NEVER_WRITTEN) - set(models), "NEVER_WRITTEN names a model that is gone"


def test_every_artifact_field_is_in_its_table():
    page = artifacts_markdown()
    for model, _ in ARTIFACTS:
        section = _section(page, f"## {model.__name__}")
        for name in model.model_fields:
            assert f"| `{name}` |" in section, f"{model.__name__}.{name}"


def test_nested_types_are_tabled_once_and_linked():
    page = artifacts_markdown()
    assert page.count("\n### TrainConfig\n") == 1
    assert "| `train` | [TrainConfig](#trainconfig) | required |" in page
    assert "| `seed` | integer (≥ 0, ≤ 4294967295) | `0` |" in _section(page, "### TrainConfig")


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES


def test_ci_runs_the_readmes_set_up_and_test_commands():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    for command in ("make install demo", "make test", "make docs"):
        assert f"\n{command}" in readme
        assert f"\n{command}\n" in ci


@NEEDS_MKDOCS
def test_the_site_builds_strictly(docs_site):
    site = docs_site
    cli_page = (site / "reference" / "cli.html").read_text(encoding="utf-8")
    assert "handover finetune-detector" in cli_page
    assert "FeatureStore" in (site / "reference" / "artifacts.html").read_text(encoding="utf-8")
