"""`handover extract`: frames in, the paper's feature store out.

One loop (`_process`) serves `extract` (which writes the store, resumably), `iter_extract` (which `predict`
consumes) and, one frame at a time, `load_modules`/`detect_frame` (live): frames are decoded ahead in worker
threads, run through the three perception modules in fixed-size batches, and the object, person and face of each
frame are selected (the largest box wins). A `Runner` (extract_ray) may run the models elsewhere instead. The
options live in extract_config, the resumable sidecar in extract_resume, the summary and store meta in
extract_summary.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from handover_cli.console import QUIET, Reporter
from handover_cli.devices import precision_line, resolve_device, resolve_precision
from handover_cli.errors import HandoverError, InputError, MissingWeightsError, OutputError, first_line
from handover_cli.io.frames import Frame, FramePlan, iter_frames, plan_frames
from handover_cli.io.store import atomic_write_json, ensure_dir
from handover_cli.labels.book import open_store
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    HeadPose,
    HeadPoseEstimation,
    KeypointDetection,
    ObjectDetection,
)
from handover_cli.selection import largest_index, select_face
from handover_cli.shards import plan_order, shard_plan
from handover_cli.stages.extract_config import ExtractConfig, _Setup
from handover_cli.stages.extract_resume import open_sidecar, resume_settings
from handover_cli.stages.extract_summary import ExtractSummary, store_meta, summarise, summary_table

# A batch also closes after this many frames that need no model (already done, or failed to decode),
# so a long resumed stretch still reports progress and memory stays bounded.
PASS_THROUGH_LIMIT = 256


# --- the shared loop -----------------------------------------------------------------------------


@dataclass
class _Item:
    record: FrameRecord
    rgb: np.ndarray | None
    fresh: bool  # computed in this run (not taken from the sidecar)
    modelled: bool = False  # run through the models (the frames per second count these)


class Runner(Protocol):
    """Where the models run when not in this process (extract_ray): the same batches `_process` yields."""

    def device(self, config: ExtractConfig) -> torch.device: ...

    def batches(
        self, setup: _Setup, config: ExtractConfig, base_dir: Path, reporter: Reporter, done: dict
    ) -> Iterator[list[_Item]]: ...


def default_modules(config: ExtractConfig) -> dict:
    from handover_cli.perception import build_modules

    return build_modules(
        profile=config.profile,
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


def _load(setup: _Setup, reporter: Reporter, requested: str = "auto") -> None:
    reporter.notice(f"loading models on {setup.device}, {precision_line(requested, setup.precision, setup.device)}")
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


def _headpose(module, images: list[np.ndarray], people: list) -> list:
    """Head pose from the pixels, or (a module that `reads_keypoints`, profile realtime) from each frame's people."""
    if not getattr(module, "reads_keypoints", False):
        return _detect("headpose", module, images)
    ok = [person for person in people if not isinstance(person, _ModuleFailure)]
    faces = iter(module.from_keypoints(ok))
    return [person if isinstance(person, _ModuleFailure) else next(faces) for person in people]


def _finish(batch: list[Frame], modules: dict, done: dict[tuple[str, str], FrameRecord]) -> list[_Item]:
    images = [frame.rgb for frame in batch if frame.rgb is not None]
    if images:
        objects = _detect("object", modules["object"], images)
        people = _detect("keypoints", modules["keypoints"], images)
        results = iter(zip(objects, people, _headpose(modules["headpose"], images, people), strict=True))
    else:
        results = iter(())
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
    _load(setup, reporter, config.precision)
    for batch in _process(setup, config, Path(base_dir), reporter):
        for item in batch:
            yield item.record, item.rgb


def load_modules(config: ExtractConfig, *, modules: dict | None = None, reporter: Reporter = QUIET) -> dict:
    """The three perception modules, loaded, for frames that arrive one at a time (`detect_frame`)."""
    modules, device, precision = _checked_modules(config, modules)
    _load(_Setup(modules, FramePlan(), device, precision), reporter, config.precision)
    return modules


def detect_frame(record: FrameRecord, rgb: np.ndarray, modules: dict) -> FrameRecord:
    """One decoded frame through the loaded modules: its record with detections selected, or the error status
    of a module that failed on it."""
    return _finish([Frame(record, rgb)], modules, {})[0].record


# --- the stage -----------------------------------------------------------------------------------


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
    sidecar, done = open_sidecar(output, resume_settings(config, setup), overwrite, reporter)
    base_dir = output.parent
    if runner is None:
        _load(setup, reporter, config.precision)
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
    store = FeatureStore(meta=store_meta(config, setup, records, base_dir), frames=records)
    atomic_write_json(output, store)
    sidecar.remove()
    open_store(output, reporter.notice)  # the journal's labels onto the store (a re-extraction keeps them)
    summary = summarise(records, setup, output)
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
