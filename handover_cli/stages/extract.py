"""`handover extract`: frames in, the paper's feature store out.

One loop (`_process`) serves both `extract` (which writes the store, resumably) and `iter_extract` (which
`predict` consumes): frames are decoded ahead in worker threads, run through the three perception modules in
fixed-size batches, and the object, person and face of each frame are selected (the largest box wins).

Resuming: after each batch its records are appended to `<output>.partial.jsonl`, whose first line holds the
settings that shape the results. A re-run with the same settings reuses every record whose frame key and file
hash match, so Ctrl-C or `kill -9` loses at most the batch in flight; the final store is written atomically and
the sidecar removed.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch
from pydantic import Field, ValidationError
from rich.table import Table

from handover_cli.config import option_error
from handover_cli.console import QUIET, Reporter
from handover_cli.devices import DeviceName, resolve_device
from handover_cli.errors import HandoverError, InputError, MissingWeightsError, OutputError, first_line
from handover_cli.io.frames import (
    MANIFEST_NAME,
    Frame,
    FramePlan,
    SliceOptions,
    iter_frames,
    plan_frames,
    relative_file,
)
from handover_cli.io.store import Sidecar, atomic_write_json, ensure_dir
from handover_cli.io.video import check_selection
from handover_cli.schemas import (
    MAX_DETECTOR_SIDE,
    MIN_DETECTOR_SIDE,
    FeatureStore,
    FrameRecord,
    HeadPose,
    HeadPoseEstimation,
    InputFile,
    KeypointDetection,
    ObjectDetection,
    StoreMeta,
    Strict,
    input_file,
)
from handover_cli.selection import largest_index, select_face
from handover_cli.shards import folder_hash, parse_shard, plan_order, shard_plan

SIDECAR_KIND = "extract_sidecar"
SIDECAR_VERSION = 1
# Settings that change speed, not results: a run may be resumed with other values.
RESUME_IGNORES = frozenset({"batch_size", "workers"})
# A batch also closes after this many frames that need no model (already done, or failed to decode),
# so a long resumed stretch still reports progress and memory stays bounded.
PASS_THROUGH_LIMIT = 256


class ExtractConfig(Strict):
    """Every option of `handover extract`; recorded in the store's `meta.config`."""

    detector: Literal["resnet50", "mobilenet"] = "resnet50"
    detector_weights: str | None = Field(default=None, description="fine-tuned detector checkpoint")
    object_classes: list[str] = Field(default=["apple"], min_length=1, description="COCO names, or 'any'")
    object_score: float = Field(default=0.85, ge=0, le=1)
    person_score: float = Field(default=0.85, ge=0, le=1)
    face_prob: float = Field(default=0.95, ge=0, le=1)
    headpose_weights: str | None = None
    device: DeviceName = "auto"
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"
    batch_size: int = Field(default=4, ge=1, le=1024)
    workers: int = Field(default=2, ge=0, le=64, description="threads decoding frames ahead of the models; 0 = inline")
    min_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's shorter side (800)"
    )
    max_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's longer side cap (1333)"
    )
    every: int = Field(default=1, ge=1, description="video inputs: every Nth frame")
    fps: float | None = Field(default=None, gt=0, description="video inputs: resample to this rate")
    start: float | None = Field(default=None, ge=0, description="video inputs: from this time (s)")
    end: float | None = Field(default=None, gt=0, description="video inputs: up to this time (s)")
    shard: str | None = Field(default=None, description="K/N: only the Kth of N parts of the frames, by key")

    def slice_options(self) -> SliceOptions:
        return SliceOptions(every=self.every, fps=self.fps, start=self.start, end=self.end)


def extract_config(**options: Any) -> ExtractConfig:
    """An ExtractConfig from command-line values; a bad value is one line naming the option."""
    values = {name: str(value) if isinstance(value, Path) else value for name, value in options.items()}
    try:
        config = ExtractConfig(**values)
    except ValidationError as err:
        raise option_error(err) from err
    # Up front, whatever the inputs: a bad value is reported before any model loads.
    check_selection(config.every, config.fps, config.start, config.end)
    if config.shard is not None:
        parse_shard(config.shard)
    if config.min_size is not None and config.max_size is not None and config.min_size > config.max_size:
        raise InputError(f"--min-size {config.min_size}: must not exceed --max-size {config.max_size}")
    return config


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


# --- device and precision ------------------------------------------------------------------------


def cpu_has_fast_bf16() -> bool:
    """True on CPUs with native bf16 matrix units (AMX-BF16 or AVX512-BF16), where bf16 autocast pays off."""
    capabilities = getattr(torch.cpu, "get_capabilities", None)
    if capabilities is not None:
        found = capabilities()
        return bool(found.get("amx_bf16") or found.get("avx512_bf16"))
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def resolve_precision(requested: str, device: torch.device) -> str:
    """`auto`: fp16 on CUDA, bf16 on CPUs with native bf16, else fp32 (see docs/perception.md, "Precision")."""
    if requested == "auto":
        if device.type == "cuda":
            return "fp16"
        if device.type == "cpu" and cpu_has_fast_bf16():
            return "bf16"
        return "fp32"
    if requested == "fp16" and device.type == "cpu":
        raise InputError("--precision fp16 is for GPUs; on the CPU use bf16 (fast on CPUs with AMX) or fp32")
    return requested


# --- the shared loop -----------------------------------------------------------------------------


@dataclass
class _Item:
    record: FrameRecord
    rgb: np.ndarray | None
    fresh: bool  # computed in this run (not taken from the sidecar)
    modelled: bool = False  # run through the models (the frames per second count these)


@dataclass
class _Setup:
    modules: dict
    plan: FramePlan
    device: torch.device
    precision: str
    order: dict | None = None  # with --shard: what merge needs of the whole plan (shards.plan_order)


class Runner(Protocol):
    """Where the models run when not in this process (extract_ray): the same batches `_process` yields."""

    def device(self, config: ExtractConfig) -> torch.device: ...

    def batches(
        self, setup: _Setup, config: ExtractConfig, base_dir: Path, reporter: Reporter, done: dict
    ) -> Iterator[list[_Item]]: ...


def default_modules(config: ExtractConfig) -> dict:
    from handover_cli.perception import build_modules

    return build_modules(
        detector=config.detector,
        detector_weights=Path(config.detector_weights) if config.detector_weights else None,
        object_classes=tuple(config.object_classes),
        object_score=config.object_score,
        person_score=config.person_score,
        face_prob=config.face_prob,
        headpose_weights=Path(config.headpose_weights) if config.headpose_weights else None,
        min_size=config.min_size,
        max_size=config.max_size,
    )


def _checked_modules(
    config: ExtractConfig, modules: dict | None, runner: Runner | None = None
) -> tuple[dict, torch.device, str]:
    """The modules, device and precision, or the cheap failure (missing weights first) before any model loads."""
    modules = default_modules(config) if modules is None else modules
    missing = [line for module in modules.values() for line in module.missing_weights()]
    if missing:
        raise MissingWeightsError(missing)
    device = resolve_device(config.device) if runner is None else runner.device(config)
    return modules, device, resolve_precision(config.precision, device)


def _setup(inputs: Sequence[Path], config: ExtractConfig, modules: dict | None, runner: Runner | None = None) -> _Setup:
    """Everything that can fail cheaply, before any model loads: weights first, then device and inputs."""
    modules, device, precision = _checked_modules(config, modules, runner)
    plan = plan_frames([Path(p) for p in inputs], config.slice_options())
    if config.shard is None:
        return _Setup(modules, plan, device, precision)
    return _Setup(modules, shard_plan(plan, config.shard), device, precision, plan_order(plan))


def _load(setup: _Setup, reporter: Reporter) -> None:
    reporter.notice(f"loading models on {setup.device} ({setup.precision})")
    for module in setup.modules.values():
        module.load(setup.device, setup.precision)


def _process(
    setup: _Setup,
    config: ExtractConfig,
    base_dir: Path,
    reporter: Reporter,
    done: dict[tuple[str, str], FrameRecord] | None = None,
) -> Iterator[list[_Item]]:
    """Batches of finished records, in input order. `done` maps (frame key, sha256) to records of an
    interrupted run: those frames are hashed, not decoded or run again."""
    done = done or {}

    def skip(key: str, sha256: str) -> bool:
        return (key, sha256) in done

    frames = iter_frames(
        setup.plan, base_dir, workers=config.workers, ahead=2 * config.batch_size + config.workers, skip=skip
    )
    with reporter.progress(len(setup.plan), "extract") as advance:
        batch: list[Frame] = []
        todo = 0
        for frame in frames:
            batch.append(frame)
            todo += frame.rgb is not None
            if todo == config.batch_size or len(batch) - todo >= PASS_THROUGH_LIMIT:
                yield _finish(batch, setup.modules, done)
                advance(len(batch))
                batch, todo = [], 0
        if batch:
            yield _finish(batch, setup.modules, done)
            advance(len(batch))


@dataclass(frozen=True)
class _ModuleFailure:
    status: str


def _detect(role: str, module, images: list[np.ndarray]) -> list:
    """One module on a batch. When the batch fails, each image goes alone, so one image the model cannot take
    becomes that frame's error status instead of ending the run (and every re-run) at the same frame. User
    errors (HandoverError) and interrupts still end the run."""
    try:
        return module(images)
    except HandoverError:
        raise
    except Exception as err:
        if len(images) == 1:
            return [_ModuleFailure(f"error: {role} failed ({type(err).__name__}: {first_line(err)})")]
    return [_detect(role, module, [image])[0] for image in images]


def _finish(batch: list[Frame], modules: dict, done: dict[tuple[str, str], FrameRecord]) -> list[_Item]:
    images = [frame.rgb for frame in batch if frame.rgb is not None]
    results = iter(
        zip(*(_detect(role, modules[role], images) for role in ("object", "keypoints", "headpose")), strict=True)
        if images
        else ()
    )
    items = []
    for frame in batch:
        if frame.skipped:
            items.append(_Item(done[(frame.record.key, frame.record.sha256)], None, fresh=False))
        elif frame.rgb is None:
            items.append(_Item(frame.record, None, fresh=True))
        else:
            detections = next(results)
            failure = next((d for d in detections if isinstance(d, _ModuleFailure)), None)
            if failure is not None:
                items.append(_Item(frame.record.model_copy(update={"status": failure.status}), None, fresh=True))
            else:
                items.append(_Item(_with_detections(frame, *detections), frame.rgb, fresh=True, modelled=True))
    return items


def _with_detections(
    frame: Frame, objects: ObjectDetection, people: KeypointDetection, faces: list[HeadPose]
) -> FrameRecord:
    """Scale to original pixels (when decoded reduced) and mark the selected object, person and face."""
    sx, sy = frame.scale
    if (sx, sy) != (1.0, 1.0):
        objects, people, faces = _rescaled(objects, people, faces, sx, sy)
    person = largest_index(people.pred_boxes)
    face = select_face(
        [f.box for f in faces],
        people.pred_keypoints[person] if person is not None else None,
        people.pred_boxes[person] if person is not None else None,
    )
    return frame.record.model_copy(
        update={
            "object_detection": objects.model_copy(update={"selected": largest_index(objects.pred_boxes)}),
            "keypoint_detection": people.model_copy(update={"selected": person}),
            "head_pose_estimation": HeadPoseEstimation(predictions=list(faces), selected=face),
        }
    )


def _scale_box(box: list[float], sx: float, sy: float) -> list[float]:
    x1, y1, x2, y2 = box
    return [x1 * sx, y1 * sy, x2 * sx, y2 * sy]


def _rescaled(objects: ObjectDetection, people: KeypointDetection, faces: list[HeadPose], sx: float, sy: float):
    objects = objects.model_copy(update={"pred_boxes": [_scale_box(b, sx, sy) for b in objects.pred_boxes]})
    people = people.model_copy(
        update={
            "pred_boxes": [_scale_box(b, sx, sy) for b in people.pred_boxes],
            "pred_keypoints": [[[x * sx, y * sy, s] for x, y, s in person] for person in people.pred_keypoints],
        }
    )
    faces = [face.model_copy(update={"box": _scale_box(face.box, sx, sy)}) for face in faces]
    return objects, people, faces


# --- streaming, for predict ----------------------------------------------------------------------


def iter_extract(
    inputs: Sequence[Path],
    config: ExtractConfig,
    *,
    modules: dict | None = None,
    base_dir: Path,
    reporter: Reporter = QUIET,
) -> Iterator[tuple[FrameRecord, np.ndarray | None]]:
    """Each frame's record (detections selected, `file` relative to `base_dir`) and its RGB image (None when
    it failed to decode), in input order; nothing is written."""
    setup = _setup(inputs, config, modules)
    _load(setup, reporter)
    for batch in _process(setup, config, Path(base_dir), reporter):
        for item in batch:
            yield item.record, item.rgb


def load_modules(config: ExtractConfig, *, modules: dict | None = None, reporter: Reporter = QUIET) -> dict:
    """The three perception modules, loaded, for frames that arrive one at a time (`detect_frame`)."""
    modules, device, precision = _checked_modules(config, modules)
    _load(_Setup(modules, FramePlan(), device, precision), reporter)
    return modules


def detect_frame(record: FrameRecord, rgb: np.ndarray, modules: dict) -> FrameRecord:
    """One decoded frame through the loaded modules: its record with detections selected, or the error status
    of a module that failed on it."""
    return _finish([Frame(record, rgb)], modules, {})[0].record


# --- the stage -----------------------------------------------------------------------------------


def sidecar_path(output: Path) -> Path:
    return Path(output).with_name(Path(output).name + ".partial.jsonl")


def _resume_settings(config: ExtractConfig, setup: _Setup) -> dict[str, Any]:
    """The settings that shape the results; a sidecar is only resumed when they are equal."""
    settings = config.model_dump(mode="json", exclude=set(RESUME_IGNORES))
    settings.update(device=setup.device.type, precision=setup.precision)
    return settings


def _open_sidecar(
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
    if header.get("settings") != settings:
        changed = _changes(header.get("settings") or {}, settings)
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
    setup = _setup(inputs, config, modules, runner)
    if output.is_dir():
        raise OutputError(f"{output}: is a folder; give the feature store's file path, e.g. {output / 'feats.json'}")
    if output.exists() and not overwrite:
        raise OutputError(f"{output}: exists; pass --overwrite to replace it")
    if setup.plan.skipped:
        reporter.notice(
            f"skipped {_count(len(setup.plan.skipped), 'file')} that are not images (e.g. {setup.plan.skipped[0]})"
        )
    ensure_dir(output.parent)
    sidecar, done = _open_sidecar(output, _resume_settings(config, setup), overwrite, reporter)
    base_dir = output.parent
    if runner is None:
        _load(setup, reporter)
        batches = _process(setup, config, base_dir, reporter, done)
    else:
        batches = runner.batches(setup, config, base_dir, reporter, done)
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
    # A runner hands blocks back as they finish; the store keeps the plan's order.
    position = {key: i for i, key in enumerate(setup.plan.keys())}
    records.sort(key=lambda record: position[record.key])
    if not records:
        reporter.notice(f"shard {config.shard} holds none of the {setup.order['frames']} frames; its store is empty")
    elif not any(record.ok for record in records):
        sidecar.remove()
        first = records[0]
        raise InputError(f"none of the {len(records)} frames could be decoded (e.g. {first.file}: {first.status})")
    store = FeatureStore(meta=_store_meta(config, setup, records, base_dir), frames=records)
    atomic_write_json(output, store)
    sidecar.remove()
    summary = _summarise(records, setup, output)
    summary.resumed = resumed
    summary.seconds = round(time.perf_counter() - started, 3)
    summary.frames_per_s = round(modelled / model_seconds, 3) if modelled and model_seconds > 0 else None
    failed = [record for record in records if not record.ok]
    if failed:
        reporter.notice(f"{_count(len(failed), 'frame')} failed (e.g. {failed[0].file}: {failed[0].status})")
    reporter.print(summary_table(summary))
    return summary


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _summarise(records: Sequence[FrameRecord], setup: _Setup, output: Path | None = None) -> ExtractSummary:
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


def _store_meta(config: ExtractConfig, setup: _Setup, records: list[FrameRecord], base_dir: Path) -> StoreMeta:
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


def _shard_of(setup: _Setup, base_dir: Path) -> dict:
    """What `merge` needs to rebuild the whole plan's store from its shards: its order, and which inputs are
    frames folders without a manifest (whose hash is over their frames, so each shard's differs)."""
    folders = [
        str(Path(path).absolute()) if path.is_dir() and not (path / MANIFEST_NAME).is_file() else None
        for path in setup.plan.inputs
    ]
    return {**setup.order, "folders": folders}
