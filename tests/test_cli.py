"""The command line as a whole: every command and alias of the app (walked from typer, so a new one is covered
without editing this file) shows its help, each alias runs its command, and every command is run for real by
some test of the suite."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from handover_cli import __version__
from handover_cli.dev.reference import root_command, walk

TESTS = Path(__file__).parent
TREE = dict(walk(root_command()))
GROUPS = {path for path, command in TREE.items() if hasattr(command, "commands")}
COMMANDS = [path for path, command in TREE.items() if not hasattr(command, "commands")]
ALIASES = {
    path[-1]: match.group(1)
    for path, command in TREE.items()
    if (match := re.match(r"Alias of \[bold\](\S+)\[/bold\]", command.help or ""))
}


def test_version(cli):
    result = cli("--version")
    assert result.exit_code == 0
    assert result.stdout == f"handover {__version__}\n"


def test_the_walk_finds_the_commands_and_aliases_the_pipeline_needs():
    assert {"slice", "extract", "label", "train", "eval", "predict", "models", "datasets"} <= {p[0] for p in COMMANDS}
    assert ALIASES == {"slice-video": "slice", "evaluate": "eval"}


def test_top_level_help_lists_every_command_and_alias(cli):
    result = cli("--help")
    assert result.exit_code == 0
    for name in {path[0] for path in COMMANDS}:
        assert name in result.stdout


@pytest.mark.parametrize("path", [*sorted(GROUPS - {()}), *COMMANDS], ids=" ".join)
def test_each_command_and_group_has_help(cli, path):
    result = cli(*path, "--help")
    assert result.exit_code == 0
    assert f"Usage: handover {' '.join(path)}" in result.stdout


# typer's names for a value's Python type, which the help shows where a parameter has no metavar.
TYPER_TYPES = re.compile(r"<(path|int|integer|float|str|text|bool|list\[\w+\])>")


@pytest.mark.parametrize("path", [(), *sorted(GROUPS - {()}), *COMMANDS], ids=" ".join)
def test_the_terminal_help_names_each_value_by_its_metavar(cli, path):
    result = cli(*path, "--help")
    assert not TYPER_TYPES.search(result.stdout), result.stdout


def _panels(text: str) -> dict[str, list[str]]:
    """The options of each panel of a rich help text, by the panel's title."""
    panels: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        if title := re.match(r"╭─ (.+?) ─", line):
            current = panels.setdefault(title.group(1), [])
        elif current is not None and (flag := re.match(r"│ (?:\*  |   )?(--[\w-]+)", line)):
            current.append(flag.group(1))
    return panels


def test_predict_help_reads_in_panels(cli):
    panels = _panels(cli("predict", "--help").stdout)
    assert list(panels) == ["Arguments", "Options", "Output", "Decision rule", "Perception", "Video inputs", "Live"]
    assert panels["Options"] == ["--model", "--frame-rate", "--help"]
    assert panels["Output"] == ["--output", "--annotate", "--events", "--features", "--keep-events"]
    assert panels["Decision rule"][0] == "--smoothing" and "--min-duration" in panels["Decision rule"]
    assert {"--detector", "--object-classes", "--profile", "--device", "--precision"} <= set(panels["Perception"])
    assert panels["Video inputs"] == ["--every", "--fps", "--start", "--end"]
    assert panels["Live"] == [
        "--camera", "--source", "--realtime", "--max-latency", "--stall-timeout", "--events-only", "--preview"
    ]  # fmt: skip


@pytest.mark.parametrize(
    "name,titles",
    [
        ("train", ["Arguments", "Options", "Model", "Decision rule"]),
        ("eval", ["Arguments", "Options", "Model", "Decision rule"]),
        ("extract", ["Arguments", "Options", "Perception", "Video inputs", "Shards and Ray"]),
    ],
)
def test_long_option_lists_read_in_panels(cli, name, titles):
    panels = _panels(cli(name, "--help").stdout)
    assert list(panels) == titles
    assert "--device" in panels[titles[2]] and "--device" not in panels["Options"]


@pytest.mark.parametrize("alias,name", sorted(ALIASES.items()))
def test_alias_help_names_its_command(cli, alias, name):
    result = cli(alias, "--help")
    assert result.exit_code == 0
    assert f"Alias of {name}." in " ".join(result.stdout.split())


@pytest.mark.parametrize("alias,name", [("slice-video", "slice"), ("evaluate", "eval")])
def test_each_alias_runs_its_command(cli, tmp_path, alias, name):
    args = (tmp_path / "missing.json", "-o", tmp_path / "out")
    ran, alias_ran = cli(name, *args), cli(alias, *args)
    assert alias_ran.exit_code == ran.exit_code != 0
    assert alias_ran.stderr == ran.stderr
    assert alias_ran.stderr.startswith("error: ")


def test_extract_features_still_runs_extract_after_a_notice_naming_it(cli, tmp_path):
    """The store keeps detections, never features: the old name is hidden, and says which to use."""
    args = (tmp_path / "missing", "-o", tmp_path / "feats.json")
    ran, old_ran = cli("extract", *args), cli("extract-features", *args)
    assert old_ran.exit_code == ran.exit_code == 1
    assert old_ran.stderr == "note: `handover extract-features` is deprecated; use `handover extract`\n" + ran.stderr
    assert "extract-features" not in cli("--help").stdout


@pytest.mark.parametrize("args", [(), ("feats.json", "-o", "run", "--epochs", "3"), ("--help",)], ids=str)
def test_train_mlp_is_gone_in_one_line_naming_the_mlp(cli, args):
    """It trained hgb, the default method, whatever its name said; an old script stops rather than fit another."""
    result = cli("train-mlp", *args)
    assert (result.exit_code, result.stdout) == (1, "")
    assert result.stderr == (
        "error: `handover train-mlp` is gone; it trained the default method, not an MLP: "
        "run `handover train --method mlp`\n"
    )


@pytest.mark.parametrize(
    "args,flag,path",
    [(("label", "feats.json", "--summary", "--quiet"), "--quiet", "label"), (("train", "-q"), "-q", "train"),
     (("models", "list", "--debug"), "--debug", "models list")],
)  # fmt: skip
def test_an_app_flag_after_the_command_says_where_it_goes(cli, args, flag, path):
    """Not typer's `No such option: --quiet (Possible options: --user)` box: one line saying to move it."""
    result = cli(*args)
    assert (result.exit_code, result.stdout) == (2, "")
    assert result.stderr == (
        f"error: {flag} is handover's own option: give it before the command (handover {flag} {path} ...)\n"
    )


def _parametrized(function: ast.FunctionDef) -> dict[str, list[str]]:
    """Each `pytest.mark.parametrize` argument name of `function` -> the literal strings it takes."""
    values: dict[str, list[str]] = {}
    for decorator in function.decorator_list:
        if not (isinstance(decorator, ast.Call) and getattr(decorator.func, "attr", "") == "parametrize"):
            continue
        names, cases = decorator.args[:2]
        if not (isinstance(names, ast.Constant) and isinstance(cases, ast.List | ast.Tuple)):
            continue
        names = [part.strip() for part in names.value.split(",")]
        rows = [case.elts if len(names) > 1 and isinstance(case, ast.Tuple) else [case] for case in cases.elts]
        for index, name in enumerate(names):
            cells = [row[index] for row in rows if len(row) == len(names)]
            values[name] = [
                cell.value for cell in cells if isinstance(cell, ast.Constant) and isinstance(cell.value, str)
            ]
    return values


def _invoked(call: ast.Call, parametrized: dict[str, list[str]]) -> set[tuple[str, ...]]:
    """The command paths one `cli(...)` call can run: its leading arguments after the global options, a name
    given by `pytest.mark.parametrize` standing for each of its values; none for a `--help` call."""
    words: list[list[str]] = []
    for arg in call.args:
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            words.append([arg.value])
        elif isinstance(arg, ast.Name) and arg.id in parametrized:
            words.append(parametrized[arg.id])
        else:
            break
    if any("--help" in choice for choice in words):
        return set()
    while words and all(word.startswith("-") for word in words[0]):  # global options: -q, --debug
        words = words[1:]
    found = set()
    for first in words[0] if words else []:
        seconds = words[1] if len(words) > 1 and (first,) in GROUPS else [None]
        found |= {(first,) if second is None else (first, second) for second in seconds}
    return found


def exercised() -> set[tuple[str, ...]]:
    """Every command path some test runs through the `cli` fixture with literal names (or parametrized ones)."""
    found: set[tuple[str, ...]] = set()
    for path in sorted(TESTS.glob("test_*.py")):
        for function in ast.walk(ast.parse(path.read_text())):
            if not isinstance(function, ast.FunctionDef):
                continue
            parametrized = _parametrized(function)
            for call in ast.walk(function):
                if isinstance(call, ast.Call) and getattr(call.func, "id", "") == "cli":
                    found |= _invoked(call, parametrized)
    return found


def test_every_command_and_alias_is_run_for_real_somewhere_in_the_suite():
    assert sorted(set(COMMANDS) - exercised()) == []


def test_the_scan_counts_runs_after_global_options_and_never_a_help():
    def scan(source: str, parametrized: dict | None = None) -> set:
        return _invoked(ast.parse(source).body[0].value, parametrized or {})

    assert scan('cli("-q", "datasets", "list", root)') == {("datasets", "list")}
    assert scan("cli(command, store)", {"command": ["train", "eval"]}) == {("train",), ("eval",)}
    assert scan('cli("train", "--help")') == scan('cli(name, "--help")', {"name": ["eval"]}) == set()


# The option groups and the commands that take them, each group declared once (cli/options.py).
GROUPS_TAKEN = {
    "perception": [("extract",), ("predict",)],
    "training": [("train",), ("eval",)],
    "rule": [("train",), ("eval",), ("predict",)],
    "live": [("predict",)],
}


@pytest.mark.parametrize("group,paths", sorted(GROUPS_TAKEN.items()))
def test_every_command_taking_an_option_group_shows_its_one_declaration(group, paths):
    import inspect

    from handover_cli.cli import options

    names = list(inspect.signature(getattr(options, group)).parameters)
    shown = {}
    for path in paths:
        params = {param.name: param for param in TREE[path].params}
        assert set(names) <= set(params), path
        for name in names:
            param = params[name]
            shown.setdefault(name, set()).add((tuple(param.opts), param.help, repr(param.default)))
    assert all(len(declarations) == 1 for declarations in shown.values()), shown


@pytest.mark.parametrize("name", ["hidden", "lr", "epochs", "batch_size", "weight_decay", "patience"])
def test_a_training_option_s_help_states_the_default_its_config_field_holds(name):
    from handover_cli.cli.signatures import shown
    from handover_cli.config import TrainConfig

    default = shown(TrainConfig.model_fields[name].default)
    for path in GROUPS_TAKEN["training"]:
        (param,) = [param for param in TREE[path].params if param.name == name]
        assert f"(default {default}" in param.help, (path, param.help)


def test_an_option_is_named_as_the_field_it_sets_and_keeps_its_old_spelling(cli):
    renamed = [
        (("extract",), "object_classes", "--object-classes", "--object-class"),
        (("predict",), "object_classes", "--object-classes", "--object-class"),
        (("train",), "smoothing", "--smoothing", "--smooth"),
        (("predict",), "smoothing", "--smoothing", "--smooth"),
        (("finetune-detector",), "categories", "--categories", "--category"),
    ]
    for path, name, flag, old in renamed:
        (param,) = [param for param in TREE[path].params if param.name == name]
        assert param.opts == [flag, old], path
    result = cli("predict", "x.jpg", "-m", "nowhere", "--smooth", "median")
    assert result.stderr == "error: --smoothing 'median': must be 'none', 'ema' or 'hysteresis'\n"
