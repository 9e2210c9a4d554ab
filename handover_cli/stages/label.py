"""The `handover label` stage: labels from files and options (`labels.book.run_label`), or in the browser
(`labels.server`) until interrupted."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.labels.book import LabelBook, LabelOutcome, run_label
from handover_cli.labels.server import make_server


def serve_labeller(
    target: Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    output: Path | None = None,
    frames: Path | None = None,
    user: str | None = None,
    announce: Callable[[str], None] = print,
    reporter: Reporter = QUIET,
) -> None:
    """Serve the browser labeller until interrupted; `announce` gets the page's URL once it listens."""
    if not 0 <= port <= 65535:
        raise InputError(f"--port {port}: must be 0 to 65535 (0 picks a free one)")
    book = LabelBook.open(target, output=output, frames=frames, notice=reporter.notice)
    book.check_writable()
    server = make_server(book, host=host, port=port, user=user, notice=reporter.notice)
    if host not in ("127.0.0.1", "localhost", "::1"):
        reporter.notice(f"listening on {host}: anyone who can reach this machine can change these labels")
    summary = book.summary()
    reporter.notice(
        f"{target}: {summary['frames']} frames, {summary['unlabelled']} unlabelled; labels are saved to "
        f"{book.store_path or book.audit_path} as you go; Ctrl-C stops the server"
    )
    announce(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        reporter.notice("labeller stopped; every change was saved when it was made")
    finally:
        server.server_close()


def label(
    target: Path,
    *,
    csv_path: Path | None = None,
    videos: Iterable[str] = (),
    ranges: Iterable[str] = (),
    clear: bool = False,
    source: Path | None = None,
    partial: bool = False,
    summary: bool = False,
    output: Path | None = None,
    frames: Path | None = None,
    user: str | None = None,
    serve: bool = False,
    host: str = "127.0.0.1",
    port: int = 8000,
    announce: Callable[[str], None] = print,
    reporter: Reporter = QUIET,
) -> LabelOutcome | None:
    """The `handover label` command: label from files and options, or (`serve`) in the browser."""
    videos, ranges = list(videos), list(ranges)
    if serve:
        options = {"--csv": csv_path, "--video": videos, "--ranges": ranges, "--clear": clear, "--from": source}
        given = [name for name, value in {**options, "--summary": summary, "--partial": partial}.items() if value]
        if given:
            raise InputError(f"--serve labels in the browser; run {', '.join(given)} without --serve")
        serve_labeller(
            target, host=host, port=port, output=output, frames=frames, user=user, announce=announce, reporter=reporter
        )
        return None
    return run_label(
        target, csv_path=csv_path, videos=videos, ranges=ranges, clear=clear, source=source, partial=partial,
        summary=summary, output=output, frames=frames, user=user, reporter=reporter,
    )  # fmt: skip
