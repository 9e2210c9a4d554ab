"""`handover merge a.json b.json ... -o all.json`: the stores of one extract run's parts (`--shard K/N`, or
any split of its inputs) as one store, equal to what a single run would have written.

Stores made with another toolkit version, other models, weights, settings or object classes are refused (one
line naming the first difference), and so is a frame that two stores hold with different records. Two runs
over the same frame agree only up to float noise (a batch of other frames, or another thread count, changes
the last bits of a convolution: measured up to 6e-4 px), so a frame held twice counts as the same when every
float the models compute (boxes, scores, keypoints, angles) agrees within `TOLERANCE` and all else (image size,
frame index, time, hashes, class names, selected indices, label) is equal. Labels stay with their frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import Field

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.io.frame_sources import relative_file
from handover_cli.io.store import atomic_write_json, ensure_dir, refuse_folder_for_store
from handover_cli.labels.book import open_store
from handover_cli.perception.profiles import recorded_profile
from handover_cli.perception.shards import folder_hash
from handover_cli.schemas import FeatureStore, FrameRecord, InputFile, StoreMeta, Strict
from handover_cli.stages.extract.resume import RESUME_IGNORES
from handover_cli.stages.extract.summary import folder_prefix

# Settings that may differ between the parts of one run: which part, and what changes speed only.
MERGE_IGNORES = frozenset({"shard", "shard_of", *RESUME_IGNORES})
# How far two records' numbers (pixels, degrees, scores) may differ and still be one frame's: float noise of
# batch make-up and thread count, far below anything a detection means (docs/cluster.md has the measurement).
TOLERANCE = {"abs_tol": 1e-2, "rel_tol": 1e-4}
# The parts of a record whose floats batching moves: the models' outputs. Everything else is compared exactly.
BATCH_MOVED = frozenset({"object_detection", "keypoint_detection", "head_pose_estimation"})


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
    if other.meta.toolkit_version != first.meta.toolkit_version:
        return f"another toolkit version (handover {other.meta.toolkit_version} vs {first.meta.toolkit_version})"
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


def _inputs_of(store: FeatureStore) -> str:
    return ", ".join(i.path for i in store.meta.inputs)


def _rebased(record: FrameRecord, store_dir: Path, base_dir: Path) -> FrameRecord:
    """`file` is relative to its store's folder; the merged store's may be another."""
    if record.file is None or store_dir.absolute() == base_dir.absolute():
        return record
    return record.model_copy(update={"file": relative_file(store_dir / record.file, base_dir)})


def _disagreement(left: Any, right: Any, where: str = "", moved: bool = False) -> str | None:
    """Where two records (as plain data) differ, e.g. `label`, `width (10000 vs 10001)` or
    `head_pose_estimation.predictions[0].yaw (12.5 vs 14.0), beyond float noise (...)`; None when they agree.
    Only a float batching moves (`moved`: under `BATCH_MOVED`) may differ, within `TOLERANCE`."""
    if isinstance(left, dict) and isinstance(right, dict) and left.keys() == right.keys():
        found = (
            _disagreement(left[k], right[k], f"{where}.{k}" if where else k, moved or k in BATCH_MOVED) for k in left
        )
        return next((d for d in found if d is not None), None)
    if isinstance(left, list) and isinstance(right, list):
        if len(left) != len(right):
            return f"{where} ({len(left)} vs {len(right)} entries)"
        pairs = enumerate(zip(left, right, strict=True))
        found = (_disagreement(a, b, f"{where}[{i}]", moved) for i, (a, b) in pairs)
        return next((d for d in found if d is not None), None)
    if left == right:
        return None
    noise = moved and isinstance(left, float) and isinstance(right, float)
    if noise and math.isclose(left, right, **TOLERANCE):
        return None
    if where == "label":
        return where
    beyond = f", beyond float noise (±{TOLERANCE['abs_tol']:g} or {TOLERANCE['rel_tol']:g} relative)" if noise else ""
    return f"{where} ({left!r} vs {right!r}){beyond}"


def _refusal(key: str, held: Path, other: Path, difference: str) -> str:
    if difference == "label":
        return f"frame {key}: {held} and {other} disagree on its label; relabel one of them, or merge stores of one run"
    return (
        f"frame {key}: {held} and {other} disagree on its {difference}; they hold other detections of it: "
        "merge stores whose frames do not overlap, e.g. the --shard K/N parts of one run"
    )


def merge_stores(
    paths: Sequence[Path], output: Path, *, overwrite: bool = False, reporter: Reporter = QUIET
) -> MergeSummary:
    output = Path(output)
    refuse_folder_for_store(output)
    if output.exists() and not overwrite:
        raise OutputError(f"{output}: exists; pass --overwrite to replace it")
    paths = [Path(p) for p in paths]
    stores = [open_store(path, notice=reporter.notice) for path in paths]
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
            difference = None if held == record else _disagreement(held.model_dump(), record.model_dump())
            if difference is not None:
                raise InputError(_refusal(record.key, where, path, difference))
            duplicates += 1
    records = [record for record, _ in merged.values()]
    order = _plan_order(stores)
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


def _plan_order(stores: list[FeatureStore]) -> dict | None:
    """What a shard store keeps of its run's whole plan (`shards.plan_order`), from the first shard among `stores`
    (a whole run's store, merged with its shards, has none)."""
    return next((store.meta.config["shard_of"] for store in stores if store.meta.config.get("shard_of")), None)


def _inputs(stores: list[FeatureStore], records: list[FrameRecord], base_dir: Path) -> list[InputFile]:
    """Each input as one run would have recorded it: a frames folder without a manifest is hashed over all its
    frames (each shard hashed only its own); any other input must be the same file in every store."""
    folders = (_plan_order(stores) or {}).get("folders") or [None] * len(stores[0].meta.inputs)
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
