"""Resuming an interrupted `extract`: after each batch its records are appended to the sidecar
`<output>.partial.jsonl`, whose first line holds the settings that shape the results (`resume_settings`). A re-run
with the same settings reuses every record whose frame key and file hash match (`open_sidecar`), so Ctrl-C or
`kill -9` loses at most the batch in flight; a foreign or corrupt sidecar, or one written with other settings, is
refused with a line naming what changed. `extract` removes the sidecar once the store is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from handover_cli.console import Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import Sidecar
from handover_cli.perception.run_settings import ExtractConfig, Setup
from handover_cli.schemas import FrameRecord

SIDECAR_KIND = "extract_sidecar"
SIDECAR_VERSION = 1
# Settings that change speed, not results: a run may be resumed with other values.
RESUME_IGNORES = frozenset({"batch_size", "workers"})
_DEFAULTS = ExtractConfig().model_dump(mode="json", exclude=set(RESUME_IGNORES))


def sidecar_path(output: Path) -> Path:
    return Path(output).with_name(Path(output).name + ".partial.jsonl")


def resume_settings(config: ExtractConfig, setup: Setup) -> dict[str, Any]:
    """The settings that shape the results; a sidecar is only resumed when they are equal."""
    settings = config.model_dump(mode="json", exclude=set(RESUME_IGNORES))
    settings.update(device=setup.device.type, precision=setup.precision)
    return settings


def open_sidecar(
    output: Path, settings: dict[str, Any], overwrite: bool, reporter: Reporter
) -> tuple[Sidecar, dict[tuple[str, str], FrameRecord]]:
    sidecar = Sidecar(sidecar_path(output))
    if overwrite:
        sidecar.remove()
    rows = sidecar.read()  # a torn tail is dropped; a file whose line 1 is not an object is refused
    foreign = OutputError(f"{sidecar.path}: not a resumable extract run; remove it or pass --overwrite")
    if rows and rows[0].get("kind") != SIDECAR_KIND:
        raise foreign
    if len(rows) <= 1:  # nothing done yet (or a torn header): start afresh whatever the settings were
        sidecar.remove()
        sidecar.append([{"kind": SIDECAR_KIND, "version": SIDECAR_VERSION, "settings": settings}])
        return sidecar, {}
    header = rows[0]
    if header.get("version") != SIDECAR_VERSION:
        raise foreign
    # a sidecar from before an option (--profile, --objects, --hands) was written with its default
    recorded = {**_DEFAULTS, **(header.get("settings") or {})}
    if recorded != settings:
        changed = _changes(recorded, settings)
        raise InputError(
            f"{sidecar.path}: an interrupted run with other settings ({changed}); "
            "re-run with its options to resume, or pass --overwrite to start afresh"
        )
    done = {}
    for number, row in enumerate(rows[1:], start=2):
        try:
            record = FrameRecord.model_validate(row.get("record"))
        except ValidationError as err:
            raise OutputError(
                f"{sidecar.path}: line {number} is not a frame record ({err.errors()[0]['msg']}); "
                "pass --overwrite to start afresh"
            ) from err
        done[(record.key, record.sha256)] = record
    reporter.notice(f"resuming: {len(done)} frames already done in {sidecar.path}")
    return sidecar, done


def _changes(old: dict[str, Any], new: dict[str, Any]) -> str:
    names = sorted(set(old) | set(new))
    return ", ".join(
        f"{name}: {old.get(name)!r} -> {new.get(name)!r}" for name in names if old.get(name) != new.get(name)
    )
