"""The documentation: the generated references cover the whole CLI and every artifact, the README stays a front
door, and the site builds with `mkdocs build --strict` (a broken link or anchor fails it)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from handover_cli import schemas
from handover_cli.dev.reference import (
    ARTIFACTS,
    artifacts_markdown,
    cell,
    cli_markdown,
    root_command,
    visible_params,
    walk,
)

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 250


def _section(page: str, heading: str) -> str:
    """The text under `heading` up to the next heading of the same or a higher level."""
    level = heading.split(" ")[0]
    start = page.index(f"\n{heading}\n")
    ends = [page.find(f"\n{'#' * n} ", start + 1) for n in range(1, len(level) + 1)]
    ends = [end for end in ends if end != -1]
    return page[start : min(ends) if ends else len(page)]


def test_every_command_and_every_option_is_in_the_cli_reference():
    page = cli_markdown()
    commands = list(walk(root_command()))
    assert {" ".join(path) for path, _ in commands} >= {"slice", "eval", "models list", "datasets fetch", ""}
    for path, command in commands:
        heading = f"{'##' if len(path) <= 1 else '###'} `{' '.join(['handover', *path])}`"
        section = _section(page, heading)
        for param in visible_params(command):
            if param.param_type_name == "option":
                names = [*param.opts, *param.secondary_opts]
            else:
                names = [param.metavar or param.name]
            for name in names:
                assert name in section, f"{heading}: {name}"
        for name in getattr(command, "commands", {}):
            assert f"`{name}`" in section, f"{heading}: sub-command {name}"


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


def test_every_artifact_class_is_in_the_artifact_reference():
    page = artifacts_markdown()
    listed = {model for model, _ in ARTIFACTS}
    artifacts = {obj for obj in vars(schemas).values() if isinstance(obj, type) and issubclass(obj, schemas.Artifact)}
    assert artifacts - {schemas.Artifact} <= listed
    assert {schemas.PredictionLine, schemas.OnsetEvent, schemas.CheckpointHeader} <= listed
    for model in listed:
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


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None,
    reason="mkdocs or mkdocs-material is not installed (they are dev dependencies: pip install -e '.[dev]')",
)
def test_the_site_builds_strictly(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    cli_page = (site / "reference" / "cli.html").read_text(encoding="utf-8")
    assert "handover finetune-detector" in cli_page
    assert "FeatureStore" in (site / "reference" / "artifacts.html").read_text(encoding="utf-8")
