"""`handover label`'s settings: `LabelOptions`, one object the CLI and the API build and the stage takes."""

from __future__ import annotations

from pathlib import Path

from pydantic import ConfigDict

from handover_cli.config.strict import Strict
from handover_cli.loopback import HOST, LABELLER_PORT


class LabelOptions(Strict):
    """Every option of `handover label`, named as the command's: the label sources (`csv_path`, `video`,
    `ranges`, `clear`, `source` for `--from`), how they apply (`partial`, `summary`, `output`, `frames`, `user`),
    or the browser labeller (`serve` on `host`:`port`). The port's range and the sources' conflicts with `serve`
    are checked by the stage, which words them."""

    model_config = ConfigDict(frozen=True)

    csv_path: Path | None = None
    video: list[str] = []
    ranges: list[str] = []
    clear: bool = False
    source: Path | None = None
    partial: bool = False
    summary: bool = False
    output: Path | None = None
    frames: Path | None = None
    user: str | None = None
    serve: bool = False
    host: str = HOST
    port: int = LABELLER_PORT
