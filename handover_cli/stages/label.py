"""The `handover label` stage: labels from files and options (`run_label`: the sources planned by
`labels.assignments`, applied all or nothing through `labels.book`, summarised by `labels.report`), or in the browser
(`serve_labeller`, over `labels.server`) until interrupted."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from handover_cli.config import LabelOptions
from handover_cli.console import QUIET, Reporter, plural
from handover_cli.errors import InputError
from handover_cli.labels.assignments import plan_labels
from handover_cli.labels.book import LabelBook
from handover_cli.labels.report import Problem, problem_lines, summary_table
from handover_cli.labels.server import make_server
from handover_cli.schemas import LabelEvent


@dataclass
class LabelOutcome:
    """What one run changed (the journal's new events), what it skipped, and the summary when asked for."""

    events: list[LabelEvent]
    skipped: list[Problem]
    summary: dict | None

    def stdout(self) -> str | None:
        """What `handover label` prints on stdout: the summary as one JSON line, when asked for."""
        return json.dumps(self.summary) if self.summary is not None else None


def run_label(target: Path, options: LabelOptions, *, reporter: Reporter = QUIET) -> LabelOutcome:
    """Apply the label sources of `options` to `target` (all or nothing unless `partial`) and/or summarise it."""
    changing = bool(
        options.csv_path or options.video or options.ranges or options.clear or options.source or options.output
    )
    if not changing and not options.summary:
        raise InputError("nothing to do: give --csv, --video, --ranges, --from, --clear, --summary or --serve")
    book = LabelBook.open(target, output=options.output, frames=options.frames, notice=reporter.notice)
    events: list[LabelEvent] = []
    skipped: list[Problem] = []
    if changing:
        book.check_writable()
        assignments, problems = plan_labels(
            book,
            csv_path=options.csv_path,
            video=options.video,
            ranges=options.ranges,
            clear=options.clear,
            source=options.source,
            notice=reporter.notice,
        )
        if problems and not options.partial:
            # --partial is no way out where no label would apply
            rest = f", or add --partial to apply the other {plural(len(assignments), 'label')}" if assignments else ""
            summary = f"nothing written: {plural(len(problems), 'problem')}; fix them{rest}"
            raise InputError("\n".join([*problem_lines(problems), summary]))
        for line in problem_lines(problems):
            reporter.console.print(f"skipped: {line}", markup=False, highlight=False, soft_wrap=True)
        skipped = problems
        events = book.apply(assignments, user=options.user)
        written = book.store_path or book.audit_path
        reporter.notice(
            f"{written}: {plural(len(events), 'label')} changed, {len(assignments) - len(events)} already so"
            + (f", {len(problems)} skipped" if problems else "")
            + f"; audit trail {book.audit_path} ({plural(len(book.audit.events), 'event')})"
        )
    result = book.summary() if options.summary else None
    if result is not None:
        reporter.print(summary_table(result))
    return LabelOutcome(events=events, skipped=skipped, summary=result)


def serve_labeller(
    target: Path, options: LabelOptions, *, announce: Callable[[str], None] = print, reporter: Reporter = QUIET
) -> None:
    """Serve the browser labeller until interrupted; `announce` gets the page's URL once it listens."""
    if not 0 <= options.port <= 65535:
        raise InputError(f"--port {options.port}: must be 0 to 65535 (0 picks a free one)")
    book = LabelBook.open(target, output=options.output, frames=options.frames, notice=reporter.notice)
    book.check_writable()
    server = make_server(book, host=options.host, port=options.port, user=options.user, notice=reporter.notice)
    if not server.loopback:
        reporter.notice(f"listening on {options.host}: anyone who can reach this machine can change these labels")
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
    target: Path, options: LabelOptions, *, announce: Callable[[str], None] = print, reporter: Reporter = QUIET
) -> LabelOutcome | None:
    """The `handover label` command: label from files and options, or (`serve`) in the browser."""
    if options.serve:
        conflicting = {
            "--csv": options.csv_path,
            "--video": options.video,
            "--ranges": options.ranges,
            "--clear": options.clear,
            "--from": options.source,
            "--summary": options.summary,
            "--partial": options.partial,
        }
        given = [name for name, value in conflicting.items() if value]
        if given:
            raise InputError(f"--serve labels in the browser; run {', '.join(given)} without --serve")
        serve_labeller(target, options, announce=announce, reporter=reporter)
        return None
    return run_label(target, options, reporter=reporter)
