"""The batched loop of `handover extract`: frames in, selected detections out.

One loop (`process`) serves `extract` (stage.py, which writes the store, resumably), `iter_extract` (which
`predict` consumes), the Ray workers (ray_runner.py) and, one frame at a time, `load_modules`/`detect_frame`
(live): frames are decoded ahead in worker threads, run through the three perception modules in fixed-size
batches, and the object, person and face of each frame are selected (the largest box wins). `prepare` does what
can fail cheaply before any model loads; a `Runner` (ray_runner.py) may run the models elsewhere instead.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from handover_cli.console import QUIET, Reporter
from handover_cli.devices import precision_line, resolve_device, resolve_precision
from handover_cli.errors import HandoverError, MissingWeightsError, first_line
from handover_cli.io.frame_sources import Frame, FramePlan, iter_frames, plan_frames
from handover_cli.perception.run_settings import ExtractConfig, Setup, slice_options
from handover_cli.perception.shards import plan_order, shard_plan
from handover_cli.schemas import (
    FrameRecord,
    HeadPose,
    HeadPoseEstimation,
    KeypointDetection,
    ObjectDetection,
)
from handover_cli.selection import largest_index, select_face

# A batch also closes after this many frames that need no model (already done, or failed to decode),
# so a long resumed stretch still reports progress and memory stays bounded.
PASS_THROUGH_LIMIT = 256


# --- the shared loop -----------------------------------------------------------------------------


@dataclass
class Item:
    record: FrameRecord
    rgb: np.ndarray | None
    fresh: bool  # computed in this run (not taken from the sidecar)
    modelled: bool = False  # run through the models (the frames per second count these)


class Runner(Protocol):
    """Where the models run when not in this process (ray_runner.py): the same batches `process` yields."""

    def device(self, config: ExtractConfig) -> torch.device: ...

    def batches(
        self, setup: Setup, config: ExtractConfig, base_dir: Path, reporter: Reporter, done: dict
    ) -> Iterator[list[Item]]: ...


def default_modules(config: ExtractConfig) -> dict:
    from handover_cli.perception import build_modules

    return build_modules(
        profile=config.profile,
        detector=config.detector,
        objects=config.objects,
        hands=config.hands,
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


def prepare(inputs: Sequence[Path], config: ExtractConfig, modules: dict | None, runner: Runner | None = None) -> Setup:
    """Everything that can fail cheaply, before any model loads: the inputs first (a missing one is the user's
    first mistake, whatever the machine holds), then weights and device."""
    plan = plan_frames([Path(p) for p in inputs], slice_options(config))
    modules, device, precision = _checked_modules(config, modules, runner)
    if config.shard is None:
        return Setup(modules, plan, device, precision)
    return Setup(modules, shard_plan(plan, config.shard), device, precision, plan_order(plan))


def load_models(setup: Setup, reporter: Reporter, requested: str = "auto") -> None:
    reporter.notice(f"loading models on {setup.device}, {precision_line(requested, setup.precision, setup.device)}")
    for module in setup.modules.values():
        module.load(setup.device, setup.precision)


def process(
    setup: Setup,
    config: ExtractConfig,
    base_dir: Path,
    reporter: Reporter,
    done: dict[tuple[str, str], FrameRecord] | None = None,
) -> Iterator[list[Item]]:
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


def _detect_after(role: str, module, images: list[np.ndarray], people: list) -> list:
    """Objects or head pose from the pixels, or (a module that `reads_keypoints`, profiles realtime and yolo) from
    each frame's people."""
    if not getattr(module, "reads_keypoints", False):
        return _detect(role, module, images)
    ok = [person for person in people if not isinstance(person, _ModuleFailure)]
    found = iter(module.from_keypoints(ok))
    return [person if isinstance(person, _ModuleFailure) else next(found) for person in people]


def _finish(batch: list[Frame], modules: dict, done: dict[tuple[str, str], FrameRecord]) -> list[Item]:
    images = [frame.rgb for frame in batch if frame.rgb is not None]
    if images:
        people = _detect("keypoints", modules["keypoints"], images)
        objects = _detect_after("object", modules["object"], images, people)
        faces = _detect_after("headpose", modules["headpose"], images, people)
        results = iter(zip(objects, people, faces, strict=True))
    else:
        results = iter(())
    items = []
    for frame in batch:
        if frame.skipped:
            items.append(Item(done[(frame.record.key, frame.record.sha256)], None, fresh=False))
        elif frame.rgb is None:
            items.append(Item(frame.record, None, fresh=True))
        else:
            detections = next(results)
            failure = next((d for d in detections if isinstance(d, _ModuleFailure)), None)
            if failure is not None:
                items.append(Item(frame.record.model_copy(update={"status": failure.status}), None, fresh=True))
            else:
                items.append(Item(_with_detections(frame, *detections), frame.rgb, fresh=True, modelled=True))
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
            "hand_points": [[[x * sx, y * sy, s] for x, y, s in person] for person in people.hand_points],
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
    setup = prepare(inputs, config, modules)
    load_models(setup, reporter, config.precision)
    for batch in process(setup, config, Path(base_dir), reporter):
        for item in batch:
            yield item.record, item.rgb


def load_modules(config: ExtractConfig, *, modules: dict | None = None, reporter: Reporter = QUIET) -> dict:
    """The three perception modules, loaded, for frames that arrive one at a time (`detect_frame`)."""
    modules, device, precision = _checked_modules(config, modules)
    load_models(Setup(modules, FramePlan(), device, precision), reporter, config.precision)
    return modules


def detect_frame(record: FrameRecord, rgb: np.ndarray, modules: dict) -> FrameRecord:
    """One decoded frame through the loaded modules: its record with detections selected, or the error status
    of a module that failed on it."""
    return _finish([Frame(record, rgb)], modules, {})[0].record
