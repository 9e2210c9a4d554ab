"""The label book: the labels of one dataset (a feature store, or a frames folder that keeps them in its
`labels.json` only), its journal (`FEATS.labels.json` beside the store `FEATS`, one per store, so stores can share
a folder), and the two atomic writes that change them.

Matching is by frame key (`<video>/<frame>`) only, never by position. Write order: the journal first, then the
store. On every open (`LabelBook.open`, and `open_store` for the commands that only read a store), a label the
journal records but the store lacks (a crash between the two writes, or a re-created store) is rolled forward onto
the store, so a crash can neither lose a label nor leave the two files contradicting each other; a command that only
reads the store uses them without writing it. Whose journal is whose, and which of its labels are the store's due,
is `labels.journal`. Every write holds the store's OS lock (`store.store_lock`) and re-reads both files under it
first, so writers in other processes (the CLI, a running labeller) never drop each other's labels. Before per-store
journals, every store's was `labels.json` in its folder: one whose `store` names the store is still read, and moved
to the store's own name by the next write.
"""

from __future__ import annotations

import getpass
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from handover_cli.console import QUIET
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import atomic_write_json, sha256_file, store_lock
from handover_cli.labels.journal import (
    AUDIT_NAME,
    FOLDER_STORE,
    find_journal,
    journal_path,
    new_store_id,
    not_its_own,
    reconcile,
    refuse_existing_output,
    roll_notices,
)
from handover_cli.labels.names import NameIndex
from handover_cli.labels.report import summarise
from handover_cli.schemas import FeatureStore, FrameRecord, Label, LabelEvent, LabelsAudit, load_feature_store, now_iso

if TYPE_CHECKING:
    from handover_cli.io.frame_sources import ImageTask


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
        old_audit_path: Path | None = None,
        store: FeatureStore | None = None,
        store_path: Path | None = None,
        legacy: bool = False,
        create: bool = False,
        disk: tuple = (),
    ):
        self.target = target
        self.entries = entries
        self.index = {entry.key: entry for entry in entries}
        self.root = root
        self.audit_path = audit_path
        self.audit_owner = audit_owner
        self.old_audit_path = old_audit_path  # the shared `labels.json` this store's journal may still be
        self.audit_read: Path | None = None  # the file the journal was read from
        self.store = store
        self.store_path = store_path
        self.records: dict[str, FrameRecord] = store.by_key() if store is not None else {}
        self.legacy = legacy
        self.create = create
        self.audit = LabelsAudit(store=audit_owner)
        self.foreign: tuple[str, str] | None = None  # a journal not this store's: why, and what to do
        self.unmatched: list[str] = []  # keys the journal labels that name no frame here
        self.differ: dict[str, tuple[Label | None, Label | None]] = {}  # key -> (store's label, journal's)
        self.restored: list[str] = []  # keys the last write under the lock rolled forward from the journal
        self.kept: dict[str, tuple[Label | None, Label | None]] = {}  # the store's labels it journalled
        self._disk = disk  # the files' state when last read (taken before reading them) or written
        self._names: NameIndex | None = None

    # --- opening ---

    @classmethod
    def open(
        cls,
        path: Path,
        *,
        output: Path | None = None,
        frames: Path | None = None,
        notice: Callable[[str], None] | None = None,
        reading: bool = False,
        writes: bool = True,
    ) -> LabelBook:
        """A feature store (new or legacy layout) or a frames folder. `output`: write the labelled store there
        instead (required for a legacy file, which is never overwritten); `frames`: where the images are when the
        store's records do not say (legacy stores); `reading`: for a command that reads the store, which goes on
        without a damaged or foreign journal (with a notice); `writes`: whether the labels the journal restores
        are written into the store (else they hold for this command only, with a notice)."""
        path = Path(path)
        notice = notice or QUIET.notice
        if path.is_dir():
            if output is not None:
                raise InputError(f"{path}: is a frames folder; -o/--output applies to feature stores only")
            book = _open_folder(path, notice)
        else:
            book = _open_store(path, output, frames, notice)
        found = book._journal_read(book._load_audit, notice, reading)
        if book.changed_on_disk():  # another writer between reading the store and its journal: both again
            found = book._journal_read(book.reread, notice, reading)
        if book.foreign and reading:
            notice(f"{book.foreign[0]}; its labels are left out of this command")
        if book.unmatched:
            notice(
                f"{book.audit_read}: {len(book.unmatched)} of its labels are for frames not in {book.target.name} "
                f"(e.g. {book.unmatched[0]}); they stay in the journal"
            )
        if (found or book.differ) and book.store is not None and not book.legacy:
            book._roll_forward(notice, found if not writes else None)
        return book

    @staticmethod
    def _journal_read(read: Callable[[], list[str]], notice: Callable[[str], None], reading: bool) -> list[str]:
        try:
            return read()
        except InputError as err:
            if not reading:
                raise
            notice(f"{err}; its labels are left out of this command")  # a damaged journal never stops a reader
            return []

    def _roll_forward(self, notice: Callable[[str], None], used: list[str] | None) -> None:
        """Write what the journal has and the store lacks into the store, and the store's labels set outside
        `handover label` into the journal, under the lock; the notices count what was still to do then (another
        writer may have done it meanwhile). `used`: the journal's labels this command uses without writing them."""
        journal = self.audit_read.name if self.audit_read else self.audit_path.name
        if used is None:
            self.apply([])
        filled, differ = (self.restored, self.kept) if used is None else (used, self.differ)
        for line in roll_notices(self.store_path, journal, filled, differ, written=used is None):
            notice(line)

    def _load_audit(self) -> list[str]:
        """Roll the audit trail forward onto the labels read from the store (`journal.reconcile`); returns the
        keys it changed."""
        self.audit = LabelsAudit(store=self.audit_owner)
        self.foreign = None
        self.audit_read = None
        self.unmatched, self.differ = [], {}
        journal = None if self.create else find_journal(self.audit_path, self.old_audit_path, self.audit_owner)
        if journal is None:
            return []
        path, audit = journal
        self.audit_read = path
        self.foreign = not_its_own(path, audit, self.audit_owner, self._store_id())
        if self.foreign is not None:  # ignored for reading, refused for writing
            return []
        self.audit = audit
        found = reconcile(audit, self.entries)
        self.unmatched, self.differ = found.unmatched, found.differ
        for key, label in found.fill.items():
            self._set(key, label)
        return list(found.fill)

    def reread(self) -> list[str]:
        """Take the labels from the files as they are now (another process may have written them): the store's,
        then the audit trail rolled forward onto them. Returns the keys the audit changed."""
        disk = self._disk_state()
        if self.create:
            refuse_existing_output(self.store_path)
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
            self._names = NameIndex(((entry.key, entry.file) for entry in self.entries), self.target.name)
        return self._names.resolve(text)

    def summary(self) -> dict:
        """Counts per video and class, and the unlabelled frames (machine-readable)."""
        return summarise(self.target, ((entry.video, entry.frame, entry.label) for entry in self.entries))

    def record(self, key: str) -> FrameRecord | None:
        return self.records.get(key)

    # --- writing ---

    def check_writable(self) -> None:
        if self.foreign:
            raise OutputError("; ".join(self.foreign))
        if self.legacy:
            raise OutputError(
                f"{self.target}: legacy list layout (authors' release); labels are saved in a normalised store, "
                "which is never written over the original: add -o NEW.json"
            )

    def apply(self, assignments: Iterable[Assignment], user: str | None = None) -> list[LabelEvent]:
        """Under the store's lock, re-read the files, then journal and store every assignment that changes a
        label there (and any label the journal restored, and journal the store's labels set outside `handover
        label`); returns the events of the assignments."""
        self.check_writable()
        assignments = list(assignments)
        with store_lock(self.store_path or self.audit_path):
            self._adopt_old_journal()
            restored = self.restored = self.reread()
            self.check_writable()
            user, time = user or current_user(), now_iso()
            kept = self.kept = dict(self.differ)
            events = [
                LabelEvent(key=key, label=held, previous=journalled, source="store", user=user, time=time)
                for key, (held, journalled) in kept.items()
            ]
            changes = [
                LabelEvent(
                    key=a.key, label=a.label, previous=self.index[a.key].label, source=a.source, user=user, time=time
                )
                for a in assignments
                if self.index[a.key].label != a.label
            ]
            events += changes
            if events or self.create:
                self._give_store_id()
                update = {
                    "store": self.audit_owner,
                    "store_id": self._store_id(),
                    "events": [*self.audit.events, *events],
                }
                audit = self.audit.model_copy(update=update)
                atomic_write_json(self.audit_path, audit)
                self.audit = audit
                for event in events:
                    self._set(event.key, event.label)
            if self.store is not None and (changes or restored or self.create):
                atomic_write_json(self.store_path, self.store)
            self.create = False
            self._remember_disk()
        return changes

    def _store_id(self) -> str | None:
        return self.store.meta.store_id if self.store is not None else None

    def _give_store_id(self) -> None:
        """A store's first labelled write gives it its id, written into the store before the journal names it: a
        crash between leaves a journal that still binds to the store by its name."""
        if self.store is None or self.store.meta.store_id is not None:
            return
        self.store.meta.store_id = new_store_id()
        if not self.create:
            atomic_write_json(self.store_path, self.store)

    def _adopt_old_journal(self) -> None:
        """Under the lock: the shared `labels.json` that is this store's journal becomes `FEATS.labels.json` (one
        rename: nothing is copied, nothing can be lost). Left alone when the store has its own journal already."""
        if self.old_audit_path is None or self.audit_path.exists():
            return
        if find_journal(self.audit_path, self.old_audit_path, self.audit_owner) is not None:
            os.replace(self.old_audit_path, self.audit_path)

    def changed_on_disk(self) -> bool:
        """True when another process wrote the store or the audit since this book last read or wrote them."""
        return self._disk != self._disk_state()

    def _set(self, key: str, label: Label | None) -> None:
        self.index[key].label = label
        if key in self.records:
            self.records[key].label = label

    def _disk_state(self) -> tuple:
        return _files_state(self.store_path, self.audit_path)

    def _remember_disk(self) -> None:
        self._disk = self._disk_state()


def open_store(path: Path, notice: Callable[[str], None] | None = None, writes: bool = False) -> FeatureStore:
    """A feature store as every command that reads one opens it (train, eval, predict, merge, render-skeleton,
    `label --from`): with the labels its journal has and the store lacks, so a label acknowledged before a crash or
    a re-extraction is used, and nothing written; `writes`, for the store's own writer (extract, after writing
    it), writes them into it. Legacy list files are normalised (`load_feature_store`)."""
    path = Path(path)
    if path.is_dir():
        return load_feature_store(path, notice=notice)  # the one line saying a folder is not a store
    return LabelBook.open(path, notice=notice, reading=True, writes=writes).store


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


def _files_state(*paths: Path | None) -> tuple:
    def stat(path: Path | None):
        try:
            info = os.stat(path) if path is not None else None
        except FileNotFoundError:
            return None
        return info and (info.st_mtime_ns, info.st_size, info.st_ino)

    return tuple(stat(path) for path in paths)


def _open_store(path: Path, output: Path | None, frames: Path | None, notice) -> LabelBook:
    store_path = Path(output) if output is not None else path
    disk = _files_state(store_path, journal_path(store_path))
    store = load_feature_store(path, notice=notice)
    legacy = output is None and store.meta.legacy_source is not None and _is_legacy_list(path)
    if output is not None:
        refuse_existing_output(store_path)
    store_dir = path.parent
    if output is not None and os.path.abspath(store_path.parent) != os.path.abspath(store_dir):
        # Files are relative to the store: re-base them for the new location.
        for record in store.frames:
            if record.file:
                record.file = Path(os.path.relpath(store_dir / record.file, store_path.parent)).as_posix()
        store_dir = store_path.parent
    root = Path(frames) if frames is not None else store_dir
    if frames is not None and not root.is_dir():
        problem = "is a file" if root.exists() else "no such folder"
        raise InputError(f"--frames {frames}: {problem}; give the folder that holds the store's images")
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
        audit_path=journal_path(store_path),
        audit_owner=store_path.name,
        old_audit_path=store_path.parent / AUDIT_NAME,
        store=store,
        store_path=store_path,
        legacy=legacy,
        create=output is not None,
        disk=disk,
    )


def _folder_images(folder: Path, notice) -> dict[str, ImageTask]:
    """Frame key -> the image inside `folder`, keyed exactly as `handover extract` keys the folder."""
    from handover_cli.io.frame_sources import ImageTask, plan_frames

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
    disk = _files_state(None, folder / AUDIT_NAME)
    images = _folder_images(folder, notice)
    entries = []
    for key, task in images.items():
        image = _inside(task.path, folder)
        entries.append(FrameEntry(key, task.video_name, task.frame, image, image, None))
    entries.sort(key=lambda e: (e.video, e.frame))
    return LabelBook(
        target=folder, entries=entries, root=folder, audit_path=folder / AUDIT_NAME, audit_owner=FOLDER_STORE, disk=disk
    )
