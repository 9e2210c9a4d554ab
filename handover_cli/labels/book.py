"""`handover label`: set handover labels by frame key — from a CSV, whole videos, frame ranges, another store
or a labels.json — and journal every change in the audit trail `labels.json` beside the store.

Matching is by frame key (`<video>/<frame>`) only, never by position. A command either applies everything it
was given or writes nothing (`partial=True` applies the valid part and reports the rest).

Write order: the audit trail first, then the store. The audit is the journal: on every open, a label the audit
records but the store lacks (a crash between the two writes, or a re-created store) is rolled forward onto the
store, so a crash can neither lose a label nor leave the two files contradicting each other.

Every write holds the store's OS lock (`store.store_lock`) and re-reads both files under it first, so writers in
other processes (the CLI, a running labeller) never drop each other's labels.
"""

from __future__ import annotations

import csv
import getpass
import json
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import atomic_write_json, read_json, sha256_file, store_lock, validate
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    Label,
    LabelEvent,
    LabelsAudit,
    frame_key,
    load_feature_store,
    now_iso,
)

if TYPE_CHECKING:
    from handover_cli.io.frames import ImageTask

AUDIT_NAME = "labels.json"
FOLDER_STORE = "."  # LabelsAudit.store of a frames folder's labels (no feature store)
CSV_LABELS = {"0": 0, "1": 1}
CSV_HEADER_LABELS = {"label", "labels"}  # a first row whose label cell is one of these (any case) is the header
OPTION_LABELS = {"0": 0, "1": 1, "u": None}
MAX_SHOWN_PROBLEMS = 20
MAX_FRAME_DIGITS = 18  # frame numbers fit in 64 bits; longer digit strings are no frame (and int() may refuse them)
MAX_SHOWN_CHARS = 60
_KEY = re.compile(rf"^(?P<video>.+)/(?P<frame>\d{{1,{MAX_FRAME_DIGITS}}})$")
_STEM_KEY = re.compile(rf"^(?P<video>.+)_(?P<frame>\d{{1,{MAX_FRAME_DIGITS}}})$")
_RANGE = re.compile(r"^(?P<video>.+):(?P<start>\d+)-(?P<end>\d+)=(?P<label>[^=]*)$")


def label_text(label: Label | None) -> str:
    return "u" if label is None else str(label)


def _shown(text: str) -> str:
    """`text` quoted for a problem line, cut short so that one hostile cell cannot flood the terminal."""
    return repr(text if len(text) <= MAX_SHOWN_CHARS else text[:MAX_SHOWN_CHARS] + "…")


def current_user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


@dataclass(frozen=True)
class Assignment:
    """Set one frame's label (None clears it); `source` goes into the audit event."""

    key: str
    label: Label | None
    source: str


@dataclass(frozen=True)
class Problem:
    """Why one row or option cannot apply; `where` is `FILE:LINE`, the option as given, or a file."""

    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


@dataclass
class FrameEntry:
    """One frame as labelling sees it; `file` is the path the CSV may name (relative to the store or folder),
    `image` the same file relative to the served root (None when it is not inside it or unknown)."""

    key: str
    video: str
    frame: int
    file: str | None
    image: str | None
    label: Label | None


# --- the labelled dataset: a feature store, or a frames folder with labels.json only ------------------------


class LabelBook:
    """The labels of one dataset, its audit trail, and the two atomic writes that change them.

    A feature store keeps labels in its records (and the audit beside it); a frames folder without a store keeps
    them only in `FOLDER/labels.json`, which `label FEATS --from FOLDER` copies into a store later."""

    def __init__(
        self,
        *,
        target: Path,
        entries: list[FrameEntry],
        root: Path,
        audit_path: Path,
        audit_owner: str,
        store: FeatureStore | None = None,
        store_path: Path | None = None,
        legacy: bool = False,
        create: bool = False,
    ):
        self.target = target
        self.entries = entries
        self.index = {entry.key: entry for entry in entries}
        self.root = root
        self.audit_path = audit_path
        self.audit_owner = audit_owner
        self.store = store
        self.store_path = store_path
        self.records: dict[str, FrameRecord] = store.by_key() if store is not None else {}
        self.legacy = legacy
        self.create = create
        self.audit = LabelsAudit(store=audit_owner)
        self.foreign_audit: str | None = None
        self._disk: tuple = ()
        self._names: _NameIndex | None = None

    # --- opening ---

    @classmethod
    def open(
        cls,
        path: Path,
        *,
        output: Path | None = None,
        frames: Path | None = None,
        notice: Callable[[str], None] | None = None,
    ) -> LabelBook:
        """A feature store (new or legacy layout) or a frames folder. `output`: write the labelled store there
        instead (required for a legacy file, which is never overwritten); `frames`: where the images are when the
        store's records do not say (legacy stores)."""
        path = Path(path)
        notice = notice or QUIET.notice
        if path.is_dir():
            if output is not None:
                raise InputError(f"{path}: is a frames folder; -o/--output applies to feature stores only")
            book = _open_folder(path, notice)
        else:
            book = _open_store(path, output, frames, notice)
        disk = book._disk_state()
        restored = book._load_audit()
        book._disk = disk
        if restored and book.store is not None and not book.legacy:
            book.apply([])
            notice(
                f"{book.store_path}: restored {len(restored)} labels recorded in {book.audit_path.name} that "
                "the store lacked (an interrupted write, or a re-created store)"
            )
        return book

    def _load_audit(self) -> list[str]:
        """Roll the audit trail forward onto the labels read from the store; returns the keys it changed."""
        self.audit = LabelsAudit(store=self.audit_owner)
        self.foreign_audit = None
        if self.create or not self.audit_path.exists():
            return []
        data = read_json(self.audit_path, "labels audit")
        audit = validate(self.audit_path, LabelsAudit, data)
        if audit.store != self.audit_owner:
            # Not ours (two stores in one folder): ignored for reading, refused for writing.
            self.foreign_audit = (
                f"{self.audit_path}: is the audit trail of {audit.store!r}, not {self.audit_owner!r}; "
                "keep each feature store in its own folder"
            )
            return []
        self.audit = audit
        replayed = replay(audit)
        restored = [key for key, label in replayed.items() if key in self.index and self.index[key].label != label]
        for key in restored:
            self._set(key, replayed[key])
        return restored

    def reread(self) -> list[str]:
        """Take the labels from the files as they are now (another process may have written them): the store's,
        then the audit trail rolled forward onto them. Returns the keys the audit changed."""
        disk = self._disk_state()
        if self.create:
            _refuse_existing_output(self.store_path)
        elif self.store is not None:
            store = load_feature_store(self.store_path)
            records = store.by_key()
            if records.keys() != self.index.keys():
                raise InputError(
                    f"{self.store_path}: its frames changed since it was opened (re-extracted?); run the command again"
                )
            self.store, self.records = store, records
            for entry in self.entries:
                entry.label = records[entry.key].label
        else:
            for entry in self.entries:
                entry.label = None
        restored = self._load_audit()
        self._disk = disk
        return restored

    # --- reading ---

    @property
    def labels(self) -> dict[str, Label | None]:
        return {entry.key: entry.label for entry in self.entries}

    def videos(self) -> list[str]:
        return list(dict.fromkeys(entry.video for entry in self.entries))

    def resolve_name(self, text: str) -> tuple[str | None, str | None]:
        """A CSV cell -> (frame key, None) or (None, why not)."""
        if self._names is None:
            self._names = _NameIndex(self.entries)
        return self._names.resolve(text, self)

    def summary(self) -> dict:
        """Counts per video and class, and the unlabelled frames (machine-readable)."""
        per_video: dict[str, dict] = {}
        for entry in self.entries:
            row = per_video.setdefault(
                entry.video,
                {"video": entry.video, "frames": 0, "handover": 0, "not_handover": 0, "unlabelled": 0, "_u": []},
            )
            row["frames"] += 1
            if entry.label is None:
                row["unlabelled"] += 1
                row["_u"].append(entry.frame)
            else:
                row["handover" if entry.label == 1 else "not_handover"] += 1
        videos = [
            {**{k: v for k, v in row.items() if k != "_u"}, "unlabelled_frames": row["_u"]}
            for row in per_video.values()
        ]
        total = {
            name: sum(row[name] for row in videos) for name in ("frames", "handover", "not_handover", "unlabelled")
        }
        return {"target": str(self.target), **total, "videos": videos}

    def record(self, key: str) -> FrameRecord | None:
        return self.records.get(key)

    # --- writing ---

    def check_writable(self) -> None:
        if self.foreign_audit:
            raise OutputError(self.foreign_audit)
        if self.legacy:
            raise OutputError(
                f"{self.target}: legacy list layout (authors' release); labels are saved in a normalised store, "
                "which is never written over the original: add -o NEW.json"
            )

    def apply(self, assignments: Iterable[Assignment], user: str | None = None) -> list[LabelEvent]:
        """Under the store's lock, re-read the files, then journal and store every assignment that changes a
        label there (and any label the journal restored); returns the events written."""
        self.check_writable()
        assignments = list(assignments)
        with store_lock(self.store_path or self.audit_path):
            restored = self.reread()
            self.check_writable()
            user = user or current_user()
            time = now_iso()
            events = []
            for assignment in assignments:
                previous = self.index[assignment.key].label
                if previous != assignment.label:
                    events.append(
                        LabelEvent(
                            key=assignment.key,
                            label=assignment.label,
                            previous=previous,
                            source=assignment.source,
                            user=user,
                            time=time,
                        )
                    )
            if events or self.create:
                audit = self.audit.model_copy(update={"events": [*self.audit.events, *events]})
                atomic_write_json(self.audit_path, audit)
                self.audit = audit
                for event in events:
                    self._set(event.key, event.label)
            if self.store is not None and (events or restored or self.create):
                atomic_write_json(self.store_path, self.store)
            self.create = False
            self._remember_disk()
        return events

    def changed_on_disk(self) -> bool:
        """True when another process wrote the store or the audit since this book last read or wrote them."""
        return self._disk != self._disk_state()

    def _set(self, key: str, label: Label | None) -> None:
        self.index[key].label = label
        if key in self.records:
            self.records[key].label = label

    def _disk_state(self) -> tuple:
        def stat(path: Path | None):
            try:
                info = os.stat(path) if path is not None else None
            except FileNotFoundError:
                return None
            return info and (info.st_mtime_ns, info.st_size, info.st_ino)

        return stat(self.store_path), stat(self.audit_path)

    def _remember_disk(self) -> None:
        self._disk = self._disk_state()


def replay(audit: LabelsAudit) -> dict[str, Label | None]:
    """The labels an audit trail leaves: the last event of each key."""
    final: dict[str, Label | None] = {}
    for event in audit.events:
        final[event.key] = event.label
    return final


def _inside(path: Path, root: Path) -> str | None:
    """`path` relative to `root` (posix) when it lies inside it, lexically; the server re-checks symlinks."""
    relative = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
    if relative == os.pardir or relative.startswith(os.pardir + os.sep) or os.path.isabs(relative):
        return None
    return Path(relative).as_posix()


def _is_legacy_list(path: Path) -> bool:
    """The authors' list file itself (a bare JSON list), never written over; a store normalised from it keeps
    `meta.legacy_source` but is a store like any other."""
    with open(path, "rb") as handle:
        return handle.read(4096).lstrip()[:1] == b"["


def _refuse_existing_output(store_path: Path) -> None:
    """`-o` makes a new store with its own audit trail; it never takes over an existing one."""
    if store_path.exists():
        raise OutputError(
            f"{store_path}: exists; label it in place (handover label {store_path} ...) or choose a new -o path"
        )
    if (store_path.parent / AUDIT_NAME).exists():
        raise OutputError(f"{store_path.parent / AUDIT_NAME}: exists already; write the new store into its own folder")


def _open_store(path: Path, output: Path | None, frames: Path | None, notice) -> LabelBook:
    store = load_feature_store(path, notice=notice)
    legacy = output is None and store.meta.legacy_source is not None and _is_legacy_list(path)
    store_path = Path(output) if output is not None else path
    if output is not None:
        _refuse_existing_output(store_path)
    store_dir = path.parent
    if output is not None and os.path.abspath(store_path.parent) != os.path.abspath(store_dir):
        # Files are relative to the store: re-base them for the new location.
        for record in store.frames:
            if record.file:
                record.file = Path(os.path.relpath(store_dir / record.file, store_path.parent)).as_posix()
        store_dir = store_path.parent
    root = Path(frames) if frames is not None else store_dir
    found = _folder_images(root, notice) if frames is not None else {}
    entries = []
    for record in sorted(store.frames, key=lambda r: (r.video_name, r.frame)):
        image = _inside(store_dir / record.file, root) if record.file else None
        image = image or _found_image(record, found.get(record.key), root)
        entries.append(FrameEntry(record.key, record.video_name, record.frame, record.file, image, record.label))
    return LabelBook(
        target=path,
        entries=entries,
        root=root,
        audit_path=store_path.parent / AUDIT_NAME,
        audit_owner=store_path.name,
        store=store,
        store_path=store_path,
        legacy=legacy,
        create=output is not None,
    )


def _folder_images(folder: Path, notice) -> dict[str, ImageTask]:
    """Frame key -> the image inside `folder`, keyed exactly as `handover extract` keys the folder."""
    from handover_cli.io.frames import ImageTask, plan_frames

    plan = plan_frames([folder])
    if plan.skipped:
        notice(f"{folder}: {len(plan.skipped)} files that are not images were skipped")
    return {
        task.key: task for task in plan.tasks if isinstance(task, ImageTask) and _inside(task.path, folder) is not None
    }


def _found_image(record: FrameRecord, task: ImageTask | None, root: Path) -> str | None:
    """The folder's image of the store's frame with the same key; refused when the store knows the frame's
    hash and the file's differs (the folder changed, or it is another folder): a label never lands on
    another image."""
    if task is None:
        return None
    if record.sha256 is not None and sha256_file(task.path) != record.sha256:
        raise InputError(
            f"{task.path}: is not the image of frame {record.key} in the store (its sha256 differs); "
            "give the frames folder the store was extracted from, or re-extract it"
        )
    return _inside(task.path, root)


def _open_folder(folder: Path, notice) -> LabelBook:
    images = _folder_images(folder, notice)
    entries = []
    for key, task in images.items():
        image = _inside(task.path, folder)
        entries.append(FrameEntry(key, task.video_name, task.frame, image, image, None))
    entries.sort(key=lambda e: (e.video, e.frame))
    return LabelBook(
        target=folder, entries=entries, root=folder, audit_path=folder / AUDIT_NAME, audit_owner=FOLDER_STORE
    )


class _NameIndex:
    """How a CSV names a frame: its key, its file relative to the store, a unique tail of that path (e.g. the
    basename), or a `<video>_<frame>` file stem."""

    def __init__(self, entries: list[FrameEntry]):
        self.by_file: dict[str, str] = {}
        self.by_tail: dict[str, list[str]] = {}
        for entry in entries:
            if entry.file is None:
                continue
            path = entry.file.replace("\\", "/").removeprefix("./")
            self.by_file[path] = entry.key
            parts = path.split("/")
            for start in range(1, len(parts)):
                self.by_tail.setdefault("/".join(parts[start:]), []).append(entry.key)

    def resolve(self, text: str, book: LabelBook) -> tuple[str | None, str | None]:
        if text in book.index:
            return text, None
        match = _KEY.match(text)
        if match and frame_key(match["video"], int(match["frame"])) in book.index:
            return frame_key(match["video"], int(match["frame"])), None
        path = text.replace("\\", "/").removeprefix("./")
        if path in self.by_file:
            return self.by_file[path], None
        tails = self.by_tail.get(path, [])
        if len(tails) == 1:
            return tails[0], None
        if len(tails) > 1:
            return None, f"{_shown(text)} matches {len(tails)} frames ({_sample(tails)}); give the video/frame key"
        stem = _STEM_KEY.match(Path(path).stem) if "." in Path(path).name else None
        if stem and frame_key(stem["video"], int(stem["frame"])) in book.index:
            return frame_key(stem["video"], int(stem["frame"])), None
        return None, f"unknown frame {_shown(text)} (not in {book.target.name})"


def _sample(keys: list[str], n: int = 3) -> str:
    shown = ", ".join(keys[:n])
    return shown + (f", … {len(keys) - n} more" if len(keys) > n else "")


# --- collecting assignments: one layer per kind of source ---------------------------------------------------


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
            message = f"conflicts with {ref} on {_sample(keys)}: {here} here, {there} there; neither applies"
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
                layer.report(where, f"label {_shown(cells[-1])} is not 0 or 1")
                continue
            layer.add(key, CSV_LABELS[cells[-1]], f"csv:{path}:{line}", where, f"line {line}")
    except csv.Error as err:
        raise InputError(f"{path}:{reader.line_num}: not readable as CSV ({err})") from err
    if width is None:
        raise InputError(f"{path}: no rows; give lines like `video/frame,1`")
    return layer.finish()


def _option_label(option: str, text: str) -> tuple[Label | None, Problem | None]:
    if text not in OPTION_LABELS:
        return None, Problem(option, f"label {_shown(text)} is not 0, 1 or u")
    return OPTION_LABELS[text], None


def _unknown_video(book: LabelBook, video: str) -> str:
    return f"no video {_shown(video)} in {book.target.name} (videos: {_sample(book.videos(), 6)})"


def video_layer(values: Iterable[str], book: LabelBook) -> tuple[dict[str, Assignment], list[Problem]]:
    """`NAME=0|1|u`: every frame of a video."""
    layer = _Layer()
    for value in values:
        option = f"--video {value}"
        if "=" not in value:
            layer.report(option, "expected NAME=0, NAME=1 or NAME=u")
            continue
        video, text = value.rsplit("=", 1)
        label, problem = _option_label(option, text.strip())
        keys = [entry.key for entry in book.entries if entry.video == video]
        if problem is None and not keys:
            problem = Problem(option, _unknown_video(book, video))
        if problem is not None:
            layer.problems.append(problem)
            continue
        for key in keys:
            layer.add(key, label, f"video:{value}", option, f"--video {value}")
    return layer.finish()


def ranges_layer(values: Iterable[str], book: LabelBook) -> tuple[dict[str, Assignment], list[Problem]]:
    """`NAME:START-END=0|1|u`: the frames of a video whose index lies in START..END, both included."""
    layer = _Layer()
    for value in values:
        option = f"--ranges {value}"
        match = _RANGE.match(value)
        if not match:
            layer.report(option, "expected NAME:START-END=0|1|u, e.g. cam1:100-250=1")
            continue
        if max(len(match["start"]), len(match["end"])) > MAX_FRAME_DIGITS:
            layer.report(option, f"frame numbers have at most {MAX_FRAME_DIGITS} digits")
            continue
        video, start, end = match["video"], int(match["start"]), int(match["end"])
        label, problem = _option_label(option, match["label"].strip())
        if problem is None and start > end:
            problem = Problem(option, f"start {start} is after end {end}")
        in_video = [entry for entry in book.entries if entry.video == video]
        if problem is None and not in_video:
            problem = Problem(option, _unknown_video(book, video))
        keys = [entry.key for entry in in_video if start <= entry.frame <= end]
        if problem is None and not keys:
            problem = Problem(option, f"no frame of {_shown(video)} has an index in {start}-{end}")
        if problem is not None:
            layer.problems.append(problem)
            continue
        for key in keys:
            layer.add(key, label, f"ranges:{value}", option, f"--ranges {value}")
    return layer.finish()


def from_layer(other: Path, book: LabelBook, notice) -> tuple[dict[str, Assignment], list[Problem]]:
    """The labels set in another feature store (legacy layout included), a labels.json, or a frames folder's
    labels.json; frames unlabelled there are left as they are here."""
    other = Path(other)
    if other.is_dir():
        other = other / AUDIT_NAME
    data = read_json(other, "feature store or labels.json")
    if isinstance(data, dict) and data.get("kind") == "labels":
        labels = {key: label for key, label in replay(validate(other, LabelsAudit, data)).items() if label is not None}
    else:
        source = load_feature_store(other, notice=notice)
        labels = {record.key: record.label for record in source.frames if record.label is not None}
    assignments = {key: Assignment(key, label, f"from:{other}") for key, label in labels.items() if key in book.index}
    problems = [
        Problem(str(other), f"frame {key!r} is not in {book.target.name}") for key in labels if key not in book.index
    ]
    return assignments, problems


# --- the stage ------------------------------------------------------------------------------------------------


@dataclass
class LabelOutcome:
    events: list[LabelEvent]
    skipped: list[Problem]
    summary: dict | None

    def stdout(self) -> str | None:
        """What `handover label` prints on stdout: the summary as one JSON line, when asked for."""
        return json.dumps(self.summary) if self.summary is not None else None


def plan_labels(
    book: LabelBook,
    *,
    csv_path: Path | None = None,
    videos: Iterable[str] = (),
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
    layers.append(video_layer(videos, book))
    layers.append(ranges_layer(ranges, book))
    if csv_path is not None:
        layers.append(csv_layer(csv_path, book))
    merged: dict[str, Assignment] = {}
    problems: list[Problem] = []
    for assignments, layer_problems in layers:
        merged.update(assignments)
        problems += layer_problems
    return list(merged.values()), problems


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'s' * (n != 1)}"


def _problem_lines(problems: list[Problem]) -> list[str]:
    lines = [str(problem) for problem in problems[:MAX_SHOWN_PROBLEMS]]
    if len(problems) > MAX_SHOWN_PROBLEMS:
        lines.append(f"… and {len(problems) - MAX_SHOWN_PROBLEMS} more problems")
    return lines


def run_label(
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
    reporter: Reporter = QUIET,
) -> LabelOutcome:
    """Apply the given label sources to `target` (all or nothing unless `partial`) and/or summarise it."""
    videos, ranges = list(videos), list(ranges)
    changing = bool(csv_path or videos or ranges or clear or source or output)
    if not changing and not summary:
        raise InputError("nothing to do: give --csv, --video, --ranges, --from, --clear, --summary or --serve")
    book = LabelBook.open(target, output=output, frames=frames, notice=reporter.notice)
    events: list[LabelEvent] = []
    skipped: list[Problem] = []
    if changing:
        book.check_writable()
        assignments, problems = plan_labels(
            book, csv_path=csv_path, videos=videos, ranges=ranges, clear=clear, source=source, notice=reporter.notice
        )
        if problems and not partial:
            raise InputError(
                "\n".join(
                    [
                        *_problem_lines(problems),
                        f"nothing written: {_count(len(problems), 'problem')}; fix them, "
                        f"or add --partial to apply the other {_count(len(assignments), 'label')}",
                    ]
                )
            )
        for line in _problem_lines(problems):
            reporter.console.print(f"skipped: {line}", markup=False, highlight=False, soft_wrap=True)
        skipped = problems
        events = book.apply(assignments, user=user)
        written = book.store_path or book.audit_path
        reporter.notice(
            f"{written}: {len(events)} labels changed, {len(assignments) - len(events)} already so"
            + (f", {len(problems)} skipped" if problems else "")
            + f"; audit trail {book.audit_path} ({len(book.audit.events)} events)"
        )
    result = book.summary() if summary else None
    if result is not None:
        reporter.print(summary_table(result))
    return LabelOutcome(events=events, skipped=skipped, summary=result)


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
        table.add_row(
            row["video"],
            str(row["frames"]),
            str(row["handover"]),
            str(row["not_handover"]),
            str(row["unlabelled"]),
            _ranges_text(row["unlabelled_frames"]),
        )
    table.add_section()
    table.add_row(
        "all",
        str(result["frames"]),
        str(result["handover"]),
        str(result["not_handover"]),
        str(result["unlabelled"]),
        "",
    )
    return table
