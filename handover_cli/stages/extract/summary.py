"""What `extract` reports and records about a run: the `ExtractSummary` printed as one JSON line (and its rich
table), and the store's `meta`: the resolved config, the inputs' hashes (a frames folder without a manifest as
the hash of its frames, which is why `folder_prefix` is shared with `merge`), the models, and with `--shard`
what `merge` needs to rebuild the whole plan's store.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pydantic import Field
from rich.table import Table

from handover_cli.io.frame_sources import MANIFEST_NAME, FramePlan, relative_file
from handover_cli.perception.run_settings import ExtractConfig, Setup
from handover_cli.perception.shards import folder_hash
from handover_cli.schemas import FrameRecord, InputFile, StoreMeta, Strict, input_file


class ExtractSummary(Strict):
    """What `extract` did; printed as one JSON line on stdout."""

    output: str | None = None
    frames: int = 0
    ok: int = 0
    failed: int = 0
    no_person: int = Field(default=0, description="ok frames without a person")
    no_object: int = Field(default=0, description="ok frames without the object")
    no_face: int = Field(default=0, description="ok frames without a face")
    resumed: int = Field(default=0, description="frames taken from the sidecar of an interrupted run")
    skipped_files: int = Field(default=0, description="files in input folders that are not images")
    device: str = ""
    precision: str = ""
    seconds: float = 0.0
    frames_per_s: float | None = Field(default=None, description="frames run through the models per second")


def summarise(records: Sequence[FrameRecord], setup: Setup, output: Path | None = None) -> ExtractSummary:
    ok = [record for record in records if record.ok]
    return ExtractSummary(
        output=str(output) if output is not None else None,
        frames=len(records),
        ok=len(ok),
        failed=len(records) - len(ok),
        no_person=sum(1 for r in ok if r.keypoint_detection.selected is None),
        no_object=sum(1 for r in ok if r.object_detection.selected is None),
        no_face=sum(1 for r in ok if r.head_pose_estimation.selected is None),
        skipped_files=len(setup.plan.skipped),
        device=setup.device.type,
        precision=setup.precision,
    )


def summary_table(summary: ExtractSummary) -> Table:
    table = Table("frames", "ok", "failed", "no person", "no object", "no face", "resumed", "frames/s", title="extract")
    rate = f"{summary.frames_per_s:.2f}" if summary.frames_per_s is not None else "-"
    counts = (summary.frames, summary.ok, summary.failed, summary.no_person, summary.no_object, summary.no_face)
    table.add_row(*(str(n) for n in counts), str(summary.resumed), rate)
    return table


def store_meta(config: ExtractConfig, setup: Setup, records: list[FrameRecord], base_dir: Path) -> StoreMeta:
    obj = setup.modules["object"]
    return StoreMeta(
        config={
            **config.model_dump(mode="json"),
            "resolved_device": setup.device.type,
            "resolved_precision": setup.precision,
            **({"shard_of": _shard_of(setup, base_dir)} if setup.order is not None else {}),
        },
        inputs=_input_files(setup.plan, records, base_dir),
        models=[info for module in setup.modules.values() for info in module.models()],
        object_classes=list(getattr(obj, "classes", None) or config.object_classes),
    )


def _input_files(plan: FramePlan, records: list[FrameRecord], base_dir: Path) -> list[InputFile]:
    """Hashes of the inputs: a manifest, image or video file as itself; a folder without a manifest as the
    hash of its frames' (file, sha256) lines."""
    inputs = []
    for path in plan.inputs:
        manifest = path / MANIFEST_NAME
        if path.is_file():
            inputs.append(input_file(path))
        elif manifest.is_file():
            inputs.append(input_file(manifest))
        else:
            inputs.append(InputFile(path=str(path), sha256=folder_hash(records, folder_prefix(path, base_dir))))
    return inputs


def folder_prefix(path: Path, base_dir: Path) -> str:
    """How the `file` of a frame in folder `path` begins, in a store in `base_dir`."""
    folder = relative_file(path, base_dir)
    return "" if folder == "." else folder + "/"


def _shard_of(setup: Setup, base_dir: Path) -> dict:
    """What `merge` needs to rebuild the whole plan's store from its shards: its order, and which inputs are
    frames folders without a manifest (whose hash is over their frames, so each shard's differs)."""
    folders = [
        str(Path(path).absolute()) if path.is_dir() and not (path / MANIFEST_NAME).is_file() else None
        for path in setup.plan.inputs
    ]
    return {**setup.order, "folders": folders}
