"""`label`: labels from a CSV, options or another store, or in the browser."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import signatures
from handover_cli.cli.main import command, progress
from handover_cli.config import LabelOptions, build


def label_settings(
    csv_path: Annotated[
        Path | None,
        typer.Option(
            "--csv", metavar="FILE", help="Rows `frame,label` (frame: key or file name) or `video,frame,label`."
        ),
    ] = signatures.default_of(LabelOptions, "csv_path"),
    video: Annotated[
        list[str], typer.Option("--video", metavar="NAME=0|1|u", help="Label a whole video (repeatable).")
    ] = signatures.default_of(LabelOptions, "video"),
    ranges: Annotated[
        list[str],
        typer.Option(
            "--ranges", metavar="NAME:START-END=0|1|u", help="Label frame indices START..END, inclusive (repeatable)."
        ),
    ] = signatures.default_of(LabelOptions, "ranges"),
    clear: Annotated[
        bool, typer.Option("--clear", help="Unset every label first (with other sources: replace all).")
    ] = signatures.default_of(LabelOptions, "clear"),
    source: Annotated[
        Path | None,
        typer.Option(
            "--from", metavar="OTHER", help="Copy labels by frame key from a store, a label journal or a frames folder."
        ),
    ] = signatures.default_of(LabelOptions, "source"),
    partial: Annotated[
        bool, typer.Option("--partial", help="Apply the valid rows and report the rest.")
    ] = signatures.default_of(LabelOptions, "partial"),
    summary: Annotated[
        bool, typer.Option("--summary", help="Counts per video and class (JSON on stdout, table stderr).")
    ] = signatures.default_of(LabelOptions, "summary"),
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", metavar="NEW_JSON", help="Write the labelled store here (needed for a legacy file)."
        ),
    ] = signatures.default_of(LabelOptions, "output"),
    frames: Annotated[
        Path | None,
        typer.Option(
            "--frames", metavar="DIR", help="Where the images are, when the store does not say (legacy stores)."
        ),
    ] = signatures.default_of(LabelOptions, "frames"),
    user: Annotated[
        str | None, typer.Option("--user", metavar="NAME", help="Who the audit trail names (default: login).")
    ] = signatures.default_of(LabelOptions, "user"),
    serve: Annotated[
        bool, typer.Option("--serve", help="Label in the browser: prints the page's URL on stdout.")
    ] = signatures.default_of(LabelOptions, "serve"),
    host: Annotated[
        str, typer.Option("--host", metavar="ADDRESS", help="Address the labeller listens on.")
    ] = signatures.default_of(LabelOptions, "host"),
    port: Annotated[
        int, typer.Option("--port", metavar="P", help="Port of the labeller (0 picks a free one).")
    ] = signatures.default_of(LabelOptions, "port"),
) -> None:
    """`LabelOptions`' settings, each named and defaulted as its field."""


@command("label")
@signatures.groups(settings=label_settings)
def label_cmd(
    target: Annotated[Path, typer.Argument(metavar="FEATS_OR_FRAMES_DIR", help="A feature store, or a frames folder.")],
    settings: dict = None,
) -> None:
    """Set handover labels on a feature store: from a CSV, by video or range, or in a browser.

    Frames are matched by key (video/frame), never by position; nothing is written unless every row applies
    (see --partial). Every change is also recorded in the store's journal beside it, FEATS.labels.json.
    """
    from handover_cli import api

    outcome = api.label(target, build(LabelOptions, **settings), announce=typer.echo, progress=progress())
    if outcome is not None and outcome.stdout() is not None:
        typer.echo(outcome.stdout())
