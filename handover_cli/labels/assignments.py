"""Where labels come from, turned into one plan of `Assignment`s for a `LabelBook`: a CSV (`frame,label` or
`video,frame,label`, with or without a header, any of `,;\t`), `--video NAME=0|1|u`, `--ranges
NAME:START-END=0|1|u`, `--from` another store, label journal or frames folder, and `--clear`. Each kind of source is
one layer; within a layer two different labels for a frame conflict (neither applies), and `plan_labels` stacks the
layers broad to specific so that a later one overrides an earlier one frame by frame. Every row or option that
cannot apply becomes a `Problem`, in the order given; nothing here writes."""

from __future__ import annotations

import csv
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from handover_cli.console import QUIET
from handover_cli.errors import InputError
from handover_cli.io.store import read_json, validate
from handover_cli.labels.book import Assignment, LabelBook, open_store
from handover_cli.labels.journal import AUDIT_NAME, replay
from handover_cli.labels.names import MAX_FRAME_DIGITS
from handover_cli.labels.report import Problem, label_text, sample, shown
from handover_cli.schemas import Label, LabelsAudit

CSV_LABELS = {"0": 0, "1": 1}
CSV_HEADER_LABELS = {"label", "labels"}  # a first row whose label cell is one of these (any case) is the header
OPTION_LABELS = {"0": 0, "1": 1, "u": None}
_RANGE = re.compile(r"^(?P<video>.+):(?P<start>\d+)-(?P<end>\d+)=(?P<label>[^=]*)$")


@dataclass
class _Layer:
    """The assignments of one kind of source. Within a layer, a second, different label for a frame is a
    conflict (the frame is dropped: neither applies); for CSV rows an identical repeat is reported too.
    Problems keep the order of the rows or options that caused them."""

    repeats_are_problems: bool = False
    assignments: dict[str, Assignment] = field(default_factory=dict)
    first: dict[str, tuple[str, Label | None]] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    conflicts: dict[tuple[str, str], list[tuple[str, Label | None, Label | None]]] = field(default_factory=dict)
    _slots: dict[tuple[str, str], int] = field(default_factory=dict)

    def report(self, where: str, message: str) -> None:
        self.problems.append(Problem(where, message))

    def add(self, key: str, label: Label | None, source: str, where: str, ref: str) -> None:
        if key not in self.first:
            self.first[key] = (ref, label)
            self.assignments[key] = Assignment(key, label, source)
            return
        first_ref, first_label = self.first[key]
        if first_label == label:
            if self.repeats_are_problems:
                self.report(where, f"duplicate of {first_ref} ({key})")
            return
        group = (where, first_ref)
        if group not in self.conflicts:
            self._slots[group] = len(self.problems)
            self.problems.append(Problem(where, ""))  # filled in by finish(), once every frame is known
            self.conflicts[group] = []
        self.conflicts[group].append((key, label, first_label))
        self.assignments.pop(key, None)

    def finish(self) -> tuple[dict[str, Assignment], list[Problem]]:
        for (where, ref), items in self.conflicts.items():
            keys = [key for key, _, _ in items]
            here, there = label_text(items[0][1]), label_text(items[0][2])
            message = f"conflicts with {ref} on {sample(keys)}: {here} here, {there} there; neither applies"
            self.problems[self._slots[(where, ref)]] = Problem(where, message)
        return self.assignments, self.problems


def csv_layer(path: Path, book: LabelBook) -> tuple[dict[str, Assignment], list[Problem]]:
    """Rows `frame,label` (frame: key, file or file name) or `video,frame,label`; a first row whose label cell
    is the word `label` is a header, any other row is data. Labels are 0 or 1."""
    path = Path(path)
    layer = _Layer(repeats_are_problems=True)
    try:
        handle = open(path, encoding="utf-8-sig", newline="")
    except OSError as err:
        raise InputError(f"{path}: cannot read labels CSV ({err.strerror})") from err
    with handle:
        try:
            text = handle.read()
        except UnicodeDecodeError as err:
            raise InputError(f"{path}: not a UTF-8 text file ({err.reason}); save the CSV as UTF-8") from err
    try:
        dialect = csv.Sniffer().sniff(text[:4096], delimiters=",;\t") if text.strip() else csv.excel
    except csv.Error:
        dialect = csv.excel
    reader = csv.reader(text.splitlines(keepends=True), dialect)
    width = None
    try:
        for row in reader:
            line = reader.line_num
            cells = [cell.strip() for cell in row]
            if not any(cells) or cells[0].startswith("#"):
                continue
            where = f"{path}:{line}"
            if width is None:
                width = len(cells)
                if width not in (2, 3):
                    raise InputError(
                        f"{where}: expected 2 columns (frame, label) or 3 (video, frame, label), got {width}; "
                        "labels are matched by frame, never by their position in the file"
                    )
                if cells[-1].lower() in CSV_HEADER_LABELS:
                    continue
            if len(cells) != width:
                layer.report(where, f"expected {width} columns like the first row, got {len(cells)}")
                continue
            name = cells[0] if width == 2 else f"{cells[0]}/{cells[1]}"
            key, why = book.resolve_name(name)
            if key is None:
                layer.report(where, why)
                continue
            if cells[-1] not in CSV_LABELS:
                layer.report(where, f"label {shown(cells[-1])} is not 0 or 1")
                continue
            layer.add(key, CSV_LABELS[cells[-1]], f"csv:{path}:{line}", where, f"line {line}")
    except csv.Error as err:
        raise InputError(f"{path}:{reader.line_num}: not readable as CSV ({err})") from err
    if width is None:
        raise InputError(f"{path}: no rows; give lines like `video/frame,1`")
    return layer.finish()


def _unknown_video(book: LabelBook, video: str) -> str:
    return f"no video {shown(video)} in {book.target.name} (videos: {sample(book.videos(), 6)})"


# An option value's parse: why it is malformed, or the text of its label and the keys of the frames it names (or,
# where it names none, why).
_Parsed = str | tuple[str, list[str] | str]


def _option_layer(
    kind: str, values: Iterable[str], book: LabelBook, parse: Callable[[str, LabelBook], _Parsed]
) -> tuple[dict[str, Assignment], list[Problem]]:
    """`--KIND VALUE` options as a layer: each value parsed, its label checked, then its frames given the label."""
    layer = _Layer()
    for value in values:
        option = f"--{kind} {value}"
        parsed = parse(value, book)
        if isinstance(parsed, str):
            layer.report(option, parsed)
            continue
        text, keys = parsed
        label = text.strip()
        if label not in OPTION_LABELS:
            layer.report(option, f"label {shown(label)} is not 0, 1 or u")
        elif isinstance(keys, str):
            layer.report(option, keys)
        else:
            for key in keys:
                layer.add(key, OPTION_LABELS[label], f"{kind}:{value}", option, option)
    return layer.finish()


def _video_frames(value: str, book: LabelBook) -> _Parsed:
    if "=" not in value:
        return "expected NAME=0, NAME=1 or NAME=u"
    video, text = value.rsplit("=", 1)
    keys = [entry.key for entry in book.entries if entry.video == video]
    return text, keys or _unknown_video(book, video)


def _range_frames(value: str, book: LabelBook) -> _Parsed:
    match = _RANGE.match(value)
    if not match:
        return "expected NAME:START-END=0|1|u, e.g. cam1:100-250=1"
    if max(len(match["start"]), len(match["end"])) > MAX_FRAME_DIGITS:
        return f"frame numbers have at most {MAX_FRAME_DIGITS} digits"
    video, start, end = match["video"], int(match["start"]), int(match["end"])
    if start > end:
        return match["label"], f"start {start} is after end {end}"
    in_video = [entry for entry in book.entries if entry.video == video]
    if not in_video:
        return match["label"], _unknown_video(book, video)
    keys = [entry.key for entry in in_video if start <= entry.frame <= end]
    return match["label"], keys or f"no frame of {shown(video)} has an index in {start}-{end}"


def video_layer(values: Iterable[str], book: LabelBook) -> tuple[dict[str, Assignment], list[Problem]]:
    """`NAME=0|1|u`: every frame of a video."""
    return _option_layer("video", values, book, _video_frames)


def ranges_layer(values: Iterable[str], book: LabelBook) -> tuple[dict[str, Assignment], list[Problem]]:
    """`NAME:START-END=0|1|u`: the frames of a video whose index lies in START..END, both included."""
    return _option_layer("ranges", values, book, _range_frames)


def from_layer(other: Path, book: LabelBook, notice) -> tuple[dict[str, Assignment], list[Problem]]:
    """The labels set in another feature store (legacy layout included; its journal rolled forward first), a
    label journal, or a frames folder's labels.json; frames unlabelled there are left as they are here."""
    other = Path(other)
    if other.is_dir():
        other = other / AUDIT_NAME
    data = read_json(
        other, "feature store or label journal", "give a feature store, a labels journal or a frames folder"
    )
    if isinstance(data, dict) and data.get("kind") not in (None, "feature_store", "labels"):
        raise InputError(
            f"--from {other}: holds {data['kind']!r}, not labels; give a feature store, a labels journal or a frames "
            "folder"
        )
    if isinstance(data, dict) and data.get("kind") == "labels":
        labels = {key: label for key, label in replay(validate(other, LabelsAudit, data)).items() if label is not None}
    else:
        source = open_store(other, notice=notice)
        labels = {record.key: record.label for record in source.frames if record.label is not None}
    assignments = {key: Assignment(key, label, f"from:{other}") for key, label in labels.items() if key in book.index}
    problems = [
        Problem(str(other), f"frame {key!r} is not in {book.target.name}") for key in labels if key not in book.index
    ]
    return assignments, problems


def plan_labels(
    book: LabelBook,
    *,
    csv_path: Path | None = None,
    video: Iterable[str] = (),
    ranges: Iterable[str] = (),
    clear: bool = False,
    source: Path | None = None,
    notice=None,
) -> tuple[list[Assignment], list[Problem]]:
    """Every source as a layer, broad to specific: clear < from < video < ranges < csv; a later layer overrides
    an earlier one frame by frame (e.g. a whole video 0, then a range of it 1)."""
    layers: list[tuple[dict[str, Assignment], list[Problem]]] = []
    if clear:
        layers.append(({entry.key: Assignment(entry.key, None, "clear") for entry in book.entries}, []))
    if source is not None:
        layers.append(from_layer(source, book, notice or QUIET.notice))
    layers.append(video_layer(video, book))
    layers.append(ranges_layer(ranges, book))
    if csv_path is not None:
        layers.append(csv_layer(csv_path, book))
    merged: dict[str, Assignment] = {}
    problems: list[Problem] = []
    for assignments, layer_problems in layers:
        merged.update(assignments)
        problems += layer_problems
    return list(merged.values()), problems
