"""A store's label journal: where it lives (`FEATS.labels.json` beside the store `FEATS`; a frames folder's
`labels.json`, which before per-store journals was every store's in its folder), whose it is, and what its events
mean for the labels a store holds.

Whose: the first labelling write gives a store a random `store_id` in its meta and the journal records the same id,
so a journal follows its store when both are renamed, and a journal left beside another store of the same name
(the old one moved away, a new one written) is not taken for its own. Journals and stores from before ids are bound
by the store's file name, as they were. What it means (`reconcile`): a label the store lacks, or holds as it was
before the journal's last change of that frame (an interrupted write), is the journal's; a label the store holds
otherwise was set outside `handover label`, and the store's stands, with a notice naming the frames.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import load_artifact, read_json, refuse_folder_for_store
from handover_cli.schemas import Label, LabelEvent, LabelsAudit

AUDIT_NAME = "labels.json"  # a frames folder's journal; every store's, in its folder, before per-store journals
FOLDER_STORE = "."  # LabelsAudit.store of a frames folder's labels (no feature store)
JOURNAL_SUFFIX = ".labels.json"
SHOWN = 3  # frames a notice names before "and N more"


def journal_path(store_path: Path) -> Path:
    """The journal of the store `FEATS`: `FEATS.labels.json` beside it (`feats.json.labels.json`), named after the
    whole file name as its lock is (`feats.json.lock`), so that every store in a folder has its own."""
    store_path = Path(store_path)
    return store_path.with_name(store_path.name + JOURNAL_SUFFIX)


def new_store_id() -> str:
    return secrets.token_hex(8)


def store_id_of(path: Path) -> str | None:
    """The `store_id` of the store file at `path`; None where it has none or cannot be read (a store being replaced
    may be damaged: its replacement then starts a journal of its own)."""
    try:
        data = read_json(Path(path), "feature store")
    except InputError:
        return None
    meta = data.get("meta") if isinstance(data, dict) else None
    found = meta.get("store_id") if isinstance(meta, dict) else None
    return found if isinstance(found, str) else None


def find_journal(own: Path, old: Path | None, owner: str) -> tuple[Path, LabelsAudit] | None:
    """The journal file of the store named `owner` and what it holds: its own (`own`), else the shared `old`
    `labels.json` of older versions when its `store` names this store (another store's is not ours, and not a
    problem)."""
    for path in (own, old):
        if path is not None and path.exists():
            audit = load_artifact(path, LabelsAudit, "labels journal")
            if path == own or audit.store == owner:
                return path, audit
    return None


def not_its_own(path: Path, audit: LabelsAudit, owner: str, store_id: str | None) -> tuple[str, str] | None:
    """Why the journal at `path` is not the journal of the store named `owner` with `store_id`, and what to do
    (None: it is). A journal with an id is the store's with that id, whatever either file is called now; one
    without (older versions, a crash before a store's first labelled write finished) is the store's it names."""
    if audit.store_id is not None:
        if audit.store_id == store_id:
            return None
        ours = f"store id {store_id}" if store_id else "which has no store id"
        why = (
            f"{path}: is the label journal of another store (store id {audit.store_id}, last named "
            f"{audit.store!r}), not of {owner!r} ({ours})"
        )
    elif audit.store == owner:
        return None
    else:
        why = f"{path}: is the label journal of {audit.store!r}, not {owner!r}"
    if owner == FOLDER_STORE:  # a store's, from before per-store journals
        return why, f"rename it {audit.store}{JOURNAL_SUFFIX} (its store's own journal), then label this folder"
    return why, "move it away to start a journal of its own"


def refuse_existing_output(store_path: Path) -> None:
    """`-o` makes a new store with its own journal; it never takes over an existing one (nor an old journal left
    by an earlier store of that name)."""
    refuse_folder_for_store(store_path)
    if store_path.exists():
        raise OutputError(
            f"{store_path}: exists; label it in place (handover label {store_path} ...) or choose a new -o path"
        )
    found = find_journal(journal_path(store_path), store_path.parent / AUDIT_NAME, store_path.name)
    if found is not None:
        raise OutputError(
            f"{found[0]}: exists already (the label journal of an earlier {store_path.name}); "
            "move it away or choose another -o path"
        )


def replay(audit: LabelsAudit) -> dict[str, Label | None]:
    """The labels an audit trail leaves: the last event of each key."""
    return {key: event.label for key, event in last_events(audit.events).items()}


def last_events(events: Iterable[LabelEvent], alias: dict[str, str] | None = None) -> dict[str, LabelEvent]:
    """The last event of each key, a key read through `alias` where it names one."""
    alias = alias or {}
    return {alias.get(event.key, event.key): event for event in events}


class Frame(Protocol):
    """A frame as `reconcile` reads it (the book's `FrameEntry`)."""

    key: str
    video: str
    file: str | None
    label: Label | None


@dataclass
class Reconciled:
    """What a journal means for a store's labels: `fill`, the journal's labels of frames the store lacks or holds
    as before the journal's last change; `differ`, frame -> (the store's label, the journal's) where the store's
    was set outside `handover label`; `unmatched`, labelled keys that name no frame here."""

    fill: dict[str, Label | None] = field(default_factory=dict)
    differ: dict[str, tuple[Label | None, Label | None]] = field(default_factory=dict)
    unmatched: list[str] = field(default_factory=list)


def reconcile(audit: LabelsAudit, entries: list[Frame]) -> Reconciled:
    """The journal's events against the labels of `entries`, matched by key: a key of the older named form
    (`<video>/<file name>`) of a frame now keyed by its number is the same file, so it is read as that frame's key."""
    index = {entry.key: entry for entry in entries}
    named: dict[str, list[str]] = {}
    for entry in entries:
        if entry.file is not None:
            named.setdefault(f"{entry.video}/{Path(entry.file).name}", []).append(entry.key)
    alias = {name: keys[0] for name, keys in named.items() if len(keys) == 1 and name not in index}
    result = Reconciled()
    for key, event in last_events(audit.events, alias).items():
        if key not in index:
            if event.label is not None:
                result.unmatched.append(key)
            continue
        held = index[key].label
        if held == event.label:
            continue
        if held is None or held == event.previous:
            result.fill[key] = event.label
        else:
            result.differ[key] = (held, event.label)
    return result


def frames_named(keys: list[str]) -> str:
    """A few of `keys` for a notice: `a/1, a/2, a/3 and 15 more`."""
    shown = ", ".join(keys[:SHOWN])
    return shown if len(keys) <= SHOWN else f"{shown} and {len(keys) - SHOWN} more"


def roll_notices(
    store: Path, journal: str, filled: list[str], differ: dict[str, tuple[Label | None, Label | None]], written: bool
) -> list[str]:
    """What a roll-forward tells: the journal's labels the store lacked (`filled`), and the store's labels that
    differ from the journal's (`differ`, kept), as written (by `handover label`, extract) or used by a command
    that only reads the store."""
    lines = []
    label = f"`handover label {store} --summary`"
    if filled and written:
        lines.append(
            f"{store}: restored {len(filled)} labels recorded in {journal} that the store lacked "
            "(an interrupted write, or a re-created store)"
        )
    elif filled:
        lines.append(
            f"{store}: {len(filled)} labels recorded in {journal} that the store lacks are used for this command "
            f"only (an interrupted write, or a re-created store); {label} writes them"
        )
    if differ:
        key, (held, journalled) = next(iter(differ.items()))
        lines.append(
            f"{store}: {len(differ)} labels differ from its journal {journal}, set outside handover label "
            f"({frames_named(list(differ))}; e.g. {key}: {_shown(held)} in the store, {_shown(journalled)} in the "
            "journal); the store's are kept"
            + ("; the journal now records them" if written else f"; {label} records them in the journal")
        )
    return lines


def _shown(label: Label | None) -> str:
    return "unset" if label is None else str(label)
