"""`handover merge a.json b.json ... -o all.json`: the stores of one extract run's parts (`--shard K/N`, or
any split of its inputs) as one store, equal to what a single run would have written.

Stores made with other models, weights, settings or object classes are refused (one line naming the first
difference), and so is a frame that two stores hold with different records. Labels stay with their frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import Field

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.io.frames import relative_file
from handover_cli.io.store import atomic_write_json, ensure_dir
from handover_cli.perception.profiles import recorded_profile
from handover_cli.schemas import FeatureStore, FrameRecord, InputFile, StoreMeta, Strict, load_feature_store
from handover_cli.shards import folder_hash
from handover_cli.stages.extract_resume import RESUME_IGNORES
from handover_cli.stages.extract_summary import folder_prefix

# Settings that may differ between the parts of one run: which part, and what changes speed only.
MERGE_IGNORES = frozenset({"shard", "shard_of", *RESUME_IGNORES})


class MergeSummary(Strict):
    output: str
    stores: int
    frames: int
    duplicates: int = Field(default=0, description="frames held, identically, by more than one store")
    labelled: int = 0


def _config(store: FeatureStore) -> dict[str, Any]:
    return {name: value for name, value in store.meta.config.items() if name not in MERGE_IGNORES}


def _first_difference(first: FeatureStore, other: FeatureStore) -> str | None:
    """What makes `other` another run than `first`, or None."""
    theirs, mine = recorded_profile(other.meta.config), recorded_profile(first.meta.config)
    if theirs != mine:
        return f"another perception profile ({theirs} vs {mine})"
    if [m.model_dump() for m in other.meta.models] != [m.model_dump() for m in first.meta.models]:
        return f"other models or weights ({_models(other)} vs {_models(first)})"
    if other.meta.object_classes != first.meta.object_classes:
        return (
            f"other object classes ({', '.join(other.meta.object_classes)} vs {', '.join(first.meta.object_classes)})"
        )
    mine, theirs = _config(first), _config(other)
    for name in [*mine, *(n for n in theirs if n not in mine)]:
        if mine.get(name) != theirs.get(name):
            return f"other settings ({name}: {theirs.get(name)!r} vs {mine.get(name)!r})"
    if [i.path for i in other.meta.inputs] != [i.path for i in first.meta.inputs]:
        return f"other inputs ({_inputs_of(other)} vs {_inputs_of(first)})"
    return None


def _models(store: FeatureStore) -> str:
    return ", ".join(f"{m.name} ({m.weights_file or m.weights})" for m in store.meta.models)


def _classes(store: FeatureStore) -> str:
    return ", ".join(store.meta.object_classes)


def _inputs_of(store: FeatureStore) -> str:
    return ", ".join(i.path for i in store.meta.inputs)


def _rebased(record: FrameRecord, store_dir: Path, base_dir: Path) -> FrameRecord:
    """`file` is relative to its store's folder; the merged store's may be another."""
    if record.file is None or store_dir.absolute() == base_dir.absolute():
        return record
    return record.model_copy(update={"file": relative_file(store_dir / record.file, base_dir)})


def _differing_field(a: FrameRecord, b: FrameRecord) -> str:
    left, right = a.model_dump(), b.model_dump()
    return next(name for name in left if left[name] != right[name])


def merge_stores(
    paths: Sequence[Path], output: Path, *, overwrite: bool = False, reporter: Reporter = QUIET
) -> MergeSummary:
    output = Path(output)
    if output.exists() and not overwrite:
        raise OutputError(f"{output}: exists; pass --overwrite to replace it")
    paths = [Path(p) for p in paths]
    stores = [load_feature_store(path) for path in paths]
    first = stores[0]
    for path, store in zip(paths[1:], stores[1:], strict=True):
        difference = _first_difference(first, store)
        if difference is not None:
            raise InputError(f"{path}: made with {difference} than {paths[0]}; merge only the parts of one run")
    base_dir = output.parent
    merged: dict[str, tuple[FrameRecord, Path]] = {}
    duplicates = 0
    for path, store in zip(paths, stores, strict=True):
        for record in store.frames:
            record = _rebased(record, path.parent, base_dir)
            if record.key not in merged:
                merged[record.key] = (record, path)
                continue
            held, where = merged[record.key]
            if held != record:
                raise InputError(
                    f"frame {record.key}: {where} and {path} disagree on its {_differing_field(held, record)}; "
                    "relabel one of them, or merge stores of one run"
                )
            duplicates += 1
    records = [record for record, _ in merged.values()]
    order = first.meta.config.get("shard_of")
    if order is not None:
        # The shards' frames back in the whole plan's order: by video as planned, then by frame.
        video_at = {name: i for i, name in enumerate(order["videos"])}
        records.sort(key=lambda r: (video_at.get(r.video_name, len(video_at)), r.frame))
        _report_coverage(stores, order, len(records), reporter)
    meta = StoreMeta(
        config={name: value for name, value in first.meta.config.items() if name != "shard_of"} | {"shard": None},
        inputs=_inputs(stores, records, base_dir),
        models=first.meta.models,
        object_classes=first.meta.object_classes,
        categories=first.meta.categories,
        keypoint_names=first.meta.keypoint_names,
    )
    ensure_dir(base_dir)
    atomic_write_json(output, FeatureStore(meta=meta, frames=records))
    return MergeSummary(
        output=str(output),
        stores=len(stores),
        frames=len(records),
        duplicates=duplicates,
        labelled=sum(1 for r in records if r.label is not None),
    )


def _inputs(stores: list[FeatureStore], records: list[FrameRecord], base_dir: Path) -> list[InputFile]:
    """Each input as one run would have recorded it: a frames folder without a manifest is hashed over all its
    frames (each shard hashed only its own); any other input must be the same file in every store."""
    folders = (stores[0].meta.config.get("shard_of") or {}).get("folders") or [None] * len(stores[0].meta.inputs)
    inputs = []
    for position, (item, folder) in enumerate(zip(stores[0].meta.inputs, folders, strict=True)):
        if folder is not None:
            inputs.append(InputFile(path=item.path, sha256=folder_hash(records, folder_prefix(Path(folder), base_dir))))
            continue
        hashes = {store.meta.inputs[position].sha256 for store in stores}
        if len(hashes) > 1:
            raise InputError(f"{item.path}: the stores were made from different versions of this input")
        inputs.append(item)
    return inputs


def _report_coverage(stores: list[FeatureStore], order: dict, frames: int, reporter: Reporter) -> None:
    shards = {store.meta.config.get("shard") for store in stores}
    if frames != order["frames"]:
        reporter.notice(
            f"merged {frames} of the run's {order['frames']} frames (shards {', '.join(sorted(map(str, shards)))}); "
            "merge the missing shards too for the whole run"
        )
