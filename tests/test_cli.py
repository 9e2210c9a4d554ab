from __future__ import annotations

from typing import Annotated, get_origin

import pytest

from handover_cli import __version__

COMMANDS = ["slice", "extract", "label", "train", "eval", "predict", "models"]
ALIASES = {"slice-video": "slice", "extract-features": "extract", "train-mlp": "train", "evaluate": "eval"}


def test_version(cli):
    result = cli("--version")
    assert result.exit_code == 0
    assert result.stdout == f"handover {__version__}\n"


def test_top_level_help_lists_every_command_and_alias(cli):
    result = cli("--help")
    assert result.exit_code == 0
    for name in [*COMMANDS, *ALIASES]:
        assert name in result.stdout


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_has_help(cli, name):
    result = cli(name, "--help")
    assert result.exit_code == 0
    assert "Usage: handover" in result.stdout


@pytest.mark.parametrize("alias,name", ALIASES.items())
def test_alias_help_names_its_command(cli, alias, name):
    result = cli(alias, "--help")
    assert result.exit_code == 0
    assert f"Alias of {name}." in " ".join(result.stdout.split())


def test_commands_sharing_an_option_type_agree_on_its_default():
    # The defaults of shared options live in each command's signature (Annotated style), so they could drift apart.
    from handover_cli.cli import options
    from handover_cli.dev.reference import root_command, walk

    commands = [command for _, command in walk(root_command()) if not hasattr(command, "commands")]
    shared = {name: kind.__metadata__[0] for name, kind in vars(options).items() if get_origin(kind) is Annotated}
    assert len(shared) == 32
    for name, info in shared.items():
        uses = [param for command in commands for param in command.params if param.help == info.help]
        assert len(uses) >= 2, name
        assert len({(tuple(param.opts), repr(param.default)) for param in uses}) == 1, name
