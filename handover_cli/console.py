"""Progress and notices on stderr; stdout is left for machine-readable output. `plural` words a count in them."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")


class Reporter:
    """What stages use to talk to the user. `quiet=True` silences progress and notices, not errors."""

    def __init__(self, quiet: bool = False, console: Console | None = None):
        self.quiet = quiet
        self.console = console or Console(stderr=True, highlight=False)
        if not self.console.is_terminal and "COLUMNS" not in os.environ:
            # Logs and pipes: wide enough that the metrics tables are not cut to "accura…".
            self.console.width = 120

    def notice(self, message: str) -> None:
        if not self.quiet:
            self.console.print(message, markup=False, highlight=False, soft_wrap=True)

    def print(self, renderable) -> None:
        """A table or summary for humans (on stderr)."""
        if not self.quiet:
            self.console.print(renderable)

    @contextmanager
    def progress(self, total: int | None, description: str, unit: str = "frames") -> Iterator:
        """Yields `advance(n=1)`; shows done/total, rate and ETA."""
        if self.quiet:
            yield lambda n=1: None
            return
        columns = [
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TaskProgressColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        ]
        with Progress(*columns, console=self.console, transient=False) as bar:
            task = bar.add_task(description, total=total, rate="")

            def advance(n: int = 1) -> None:
                bar.advance(task, n)
                speed = bar.tasks[0].speed
                bar.update(task, rate=f"{speed:.2f} {unit}/s" if speed else "")

            yield advance

    def track(self, items: Iterable[T], total: int | None, description: str, unit: str = "frames") -> Iterator[T]:
        with self.progress(total, description, unit) as advance:
            for item in items:
                yield item
                advance()


QUIET = Reporter(quiet=True)


def plural(n: float, noun: str) -> str:
    """`1 frame`, `3 frames`; a float as `:g` (`0.5 CPUs`, `1 GPU`)."""
    return (f"{n:g}" if isinstance(n, float) else f"{n}") + f" {noun}" + ("" if n == 1 else "s")
