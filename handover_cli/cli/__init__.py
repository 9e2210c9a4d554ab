"""The `handover` command line: options in, one library call out; no logic lives here. `main` holds the typer
app, the global options and the error guard; `options` the option groups several commands take, each declared
once, and `signatures` how they become a command's parameters; each other module registers one group of commands
when imported (in the order `--help` lists them): `frames` (`slice`, `extract`, `merge`), `labels` (`label`),
`learning` (`train`, `eval`, `predict`) and `models` (`models`, `datasets`, `render-skeleton`,
`finetune-detector`)."""

from handover_cli.cli import frames, labels, learning, models  # noqa: F401 (each registers its commands)
from handover_cli.cli.main import app

__all__ = ["app"]
