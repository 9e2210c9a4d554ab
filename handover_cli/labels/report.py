"""What labelling tells a person: a `Problem` with one row or option, hostile text quoted short, samples of frame
keys, the problem lines of a run (at most `MAX_SHOWN_PROBLEMS`), and the summary of a dataset's labels, both as the
machine-readable dict `--summary` prints on stdout and as the table it shows on stderr. Pure functions of their
arguments: nothing here reads or writes a file."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

if TYPE_CHECKING:
    from handover_cli.schemas import Label

MAX_SHOWN_PROBLEMS = 20
MAX_SHOWN_CHARS = 60
SUMMARY_COUNTS = ("frames", "handover", "not_handover", "unlabelled")


@dataclass(frozen=True)
class Problem:
    """Why one row or option cannot apply; `where` is `FILE:LINE`, the option as given, or a file."""

    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


def label_text(label: Label | None) -> str:
    return "u" if label is None else str(label)


def shown(text: str) -> str:
    """`text` quoted for a problem line, cut short so that one hostile cell cannot flood the terminal."""
    return repr(text if len(text) <= MAX_SHOWN_CHARS else text[:MAX_SHOWN_CHARS] + "…")


def sample(keys: list[str], n: int = 3) -> str:
    listed = ", ".join(keys[:n])
    return listed + (f", … {len(keys) - n} more" if len(keys) > n else "")


def problem_lines(problems: list[Problem]) -> list[str]:
    lines = [str(problem) for problem in problems[:MAX_SHOWN_PROBLEMS]]
    if len(problems) > MAX_SHOWN_PROBLEMS:
        lines.append(f"… and {len(problems) - MAX_SHOWN_PROBLEMS} more problems")
    return lines


def summarise(target: Path, frames: Iterable[tuple[str, int, Label | None]]) -> dict:
    """Counts per video and class, and the unlabelled frames, of `(video, frame, label)` in order."""
    per_video: dict[str, dict] = {}
    unlabelled: dict[str, list[int]] = {}
    for video, frame, label in frames:
        row = per_video.setdefault(video, {"video": video, **dict.fromkeys(SUMMARY_COUNTS, 0)})
        row["frames"] += 1
        if label is None:
            row["unlabelled"] += 1
            unlabelled.setdefault(video, []).append(frame)
        else:
            row["handover" if label == 1 else "not_handover"] += 1
    videos = [{**row, "unlabelled_frames": unlabelled.get(video, [])} for video, row in per_video.items()]
    total = {name: sum(row[name] for row in videos) for name in SUMMARY_COUNTS}
    return {"target": str(target), **total, "videos": videos}


def _ranges_text(frames: list[int], limit: int = 4) -> str:
    """[0, 10, 20, 50] -> '0-20, 50' given the video's step; for humans only."""
    if not frames:
        return ""
    runs: list[list[int]] = [[frames[0], frames[0]]]
    step = min((b - a for a, b in zip(frames, frames[1:], strict=False)), default=1)
    for frame in frames[1:]:
        if frame - runs[-1][1] == step:
            runs[-1][1] = frame
        else:
            runs.append([frame, frame])
    parts = [f"{a}-{b}" if a != b else str(a) for a, b in runs[:limit]]
    return ", ".join(parts) + (", …" if len(runs) > limit else "")


def summary_table(result: dict) -> Table:
    table = Table(title=f"labels of {result['target']}")
    for column, justify in (
        ("video", "left"),
        ("frames", "right"),
        ("1 handover", "right"),
        ("0 not", "right"),
        ("unlabelled", "right"),
        ("unlabelled frames", "left"),
    ):
        table.add_column(column, justify=justify)
    for row in result["videos"]:
        table.add_row(*(str(row[name]) for name in ("video", *SUMMARY_COUNTS)), _ranges_text(row["unlabelled_frames"]))
    table.add_section()
    table.add_row("all", *(str(result[name]) for name in SUMMARY_COUNTS), "")
    return table
