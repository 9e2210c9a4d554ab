"""`label`: labels from a CSV, options or another store, or in the browser."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli.main import command, reporter
from handover_cli.loopback import HOST, LABELLER_PORT


@command("label")
def label_cmd(
    target: Annotated[Path, typer.Argument(metavar="FEATS_OR_FRAMES_DIR", help="A feature store, or a frames folder.")],
    csv_path: Annotated[
        Path | None,
        typer.Option(
            "--csv", metavar="FILE", help="Rows `frame,label` (frame: key or file name) or `video,frame,label`."
        ),
    ] = None,
    video: Annotated[
        list[str], typer.Option("--video", metavar="NAME=0|1|u", help="Label a whole video (repeatable).")
    ] = (),
    ranges: Annotated[
        list[str],
        typer.Option(
            "--ranges", metavar="NAME:START-END=0|1|u", help="Label frame indices START..END, inclusive (repeatable)."
        ),
    ] = (),
    clear: Annotated[
        bool, typer.Option("--clear", help="Unset every label first (with other sources: replace all).")
    ] = False,
    source: Annotated[
        Path | None,
        typer.Option(
            "--from", metavar="OTHER", help="Copy labels by frame key from a store, a label journal or a frames folder."
        ),
    ] = None,
    partial: Annotated[bool, typer.Option("--partial", help="Apply the valid rows and report the rest.")] = False,
    summary: Annotated[
        bool, typer.Option("--summary", help="Counts per video and class (JSON on stdout, table stderr).")
    ] = False,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", metavar="NEW_JSON", help="Write the labelled store here (needed for a legacy file)."
        ),
    ] = None,
    frames: Annotated[
        Path | None,
        typer.Option(
            "--frames", metavar="DIR", help="Where the images are, when the store does not say (legacy stores)."
        ),
    ] = None,
    user: Annotated[
        str | None, typer.Option("--user", metavar="NAME", help="Who the audit trail names (default: login).")
    ] = None,
    serve: Annotated[
        bool, typer.Option("--serve", help="Label in the browser: prints the page's URL on stdout.")
    ] = False,
    host: Annotated[str, typer.Option("--host", metavar="ADDRESS", help="Address the labeller listens on.")] = HOST,
    port: Annotated[
        int, typer.Option("--port", metavar="P", help="Port of the labeller (0 picks a free one).")
    ] = LABELLER_PORT,
) -> None:
    """Set handover labels on a feature store: from a CSV, by video or range, or in a browser.

    Frames are matched by key (video/frame), never by position; nothing is written unless every row applies
    (see --partial). Every change is also recorded in the store's journal beside it, FEATS.labels.json.
    """
    from handover_cli.stages.label import label

    outcome = label(
        target, csv_path=csv_path, videos=video, ranges=ranges, clear=clear, source=source, partial=partial,
        summary=summary, output=output, frames=frames, user=user, serve=serve, host=host, port=port,
        announce=typer.echo, reporter=reporter(),
    )  # fmt: skip
    if outcome is not None and outcome.stdout() is not None:
        typer.echo(outcome.stdout())
