"""`handover extract`, the stage: plan the frames, resume an interrupted run's sidecar, run the batches here
(loop.py) or on a `Runner` (ray_runner.py), and write the feature store atomically, with its summary.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from handover_cli.console import QUIET, Reporter, plural
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import Sidecar, atomic_write_json, ensure_dir, refuse_folder_for_store
from handover_cli.labels.book import open_store
from handover_cli.labels.journal import store_id_of
from handover_cli.perception.loop import Item, Runner, load_models, prepare, process
from handover_cli.perception.run_settings import ExtractConfig
from handover_cli.schemas import FeatureStore, FrameRecord
from handover_cli.stages.extract.resume import open_sidecar, resume_settings
from handover_cli.stages.extract.summary import ExtractSummary, store_meta, summarise, summary_table


def extract(
    inputs: Sequence[Path],
    output: Path,
    config: ExtractConfig,
    *,
    overwrite: bool = False,
    reporter: Reporter = QUIET,
    modules: dict | None = None,
    runner: Runner | None = None,
) -> ExtractSummary:
    """Run the perception modules on every frame of `inputs` and write the feature store to `output`; with a
    `runner`, the models run there (e.g. on Ray workers) and only the records come back."""
    started = time.perf_counter()
    output = Path(output)
    setup = prepare(inputs, config, modules, runner)
    refuse_folder_for_store(output)
    if output.exists() and not overwrite:
        raise OutputError(f"{output}: exists; pass --overwrite to replace it")
    if setup.plan.skipped:
        reporter.notice(
            f"skipped {plural(len(setup.plan.skipped), 'file')} that are not images (e.g. {setup.plan.skipped[0]})"
        )
    ensure_dir(output.parent)
    sidecar, done = open_sidecar(output, resume_settings(config, setup), overwrite, reporter)
    base_dir = output.parent
    if runner is None:
        load_models(setup, reporter, config.precision)
        batches = process(setup, config, base_dir, reporter, done)
    else:
        batches = runner.batches(setup, config, base_dir, reporter, done)
    records, resumed, modelled, model_seconds = _collect(batches, sidecar, reporter)
    # A runner hands blocks back as they finish; the store keeps the plan's order.
    position = {key: i for i, key in enumerate(setup.plan.keys())}
    records.sort(key=lambda record: position[record.key])
    if not records:
        reporter.notice(f"shard {config.shard} holds none of the {setup.order['frames']} frames; its store is empty")
    elif not any(record.ok for record in records):
        sidecar.remove()
        first = records[0]
        raise InputError(f"none of the {len(records)} frames could be decoded (e.g. {first.file}: {first.status})")
    store = FeatureStore(meta=store_meta(config, setup, records, base_dir), frames=records)
    store.meta.store_id = store_id_of(output)  # the store it replaces (--overwrite) keeps its journal
    atomic_write_json(output, store)
    sidecar.remove()
    open_store(output, reporter.notice, writes=True)  # the journal's labels onto the store (a re-extraction keeps them)
    summary = summarise(records, setup, output)
    summary.resumed = resumed
    summary.seconds = round(time.perf_counter() - started, 3)
    summary.frames_per_s = round(modelled / model_seconds, 3) if modelled and model_seconds > 0 else None
    failed = [record for record in records if not record.ok]
    if failed:
        reporter.notice(f"{plural(len(failed), 'frame')} failed (e.g. {failed[0].file}: {failed[0].status})")
    reporter.print(summary_table(summary))
    return summary


def _collect(
    batches: Iterator[list[Item]], sidecar: Sidecar, reporter: Reporter
) -> tuple[list[FrameRecord], int, int, float]:
    """Every batch's fresh records appended to the sidecar as they come (a stop keeps them for the resume):
    the records, how many were resumed, how many the models ran on, and the seconds the batches took."""
    records: list[FrameRecord] = []
    resumed = modelled = 0
    model_seconds = 0.0
    batch_started = time.perf_counter()
    try:
        with contextlib.closing(batches):
            for batch in batches:
                sidecar.append([{"record": item.record.model_dump(mode="json")} for item in batch if item.fresh])
                records.extend(item.record for item in batch)
                resumed += sum(1 for item in batch if not item.fresh)
                modelled += sum(1 for item in batch if item.modelled)
                model_seconds += time.perf_counter() - batch_started
                batch_started = time.perf_counter()
    except KeyboardInterrupt:
        reporter.notice(f"stopped: {len(records)} frames are kept in {sidecar.path}; run the same command to resume")
        raise
    return records, resumed, modelled, model_seconds
