"""Stand-in checkpoints: randomly initialised state dicts of each exact architecture, saved under the real
file names, so that the production loading path runs in tests without any download; and their calibrated
variant for benchmarks and speed-sensitive tests.

Random weights decide speed only through how many detections pass the thresholds (the keypoint head runs once
per kept person, NMS and the heads scale with the boxes kept), and random classification heads let either none or
dozens through. `calibrate_standins` sets the heads so that a typical frame (`scene`) gives what a real one
does: `people` people and `objects` objects of the class, and one face (MTCNN's real weights find the
astronaut's; the yolo profile's face comes from the keypoints, all made visible). It runs each detector once
on the frame at a small size (the shorter side `CALIBRATION_SIDE`; YOLO at its own size, which is small) and
moves one class logit's bias so that, after the threshold and non-maximum suppression, exactly that many
detections are left: seconds on any CPU. At other sizes and on other frames the counts are near, not equal:
benchmarks print the counts they saw.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torchvision.ops import batched_nms, box_convert, clip_boxes_to_image

from handover_cli.perception import weights
from handover_cli.perception.headpose import Hopenet
from handover_cli.vocab import COCO_CATEGORIES

ROOT = Path(__file__).resolve().parents[1]
ASTRONAUT = ROOT.parent / "shared" / "fixtures" / "astronaut.png"
CALIBRATION_SIDE = 320
PERSON_LABEL = 1
# Torchvision's box-head NMS threshold (YOLO's is perception.yolo.NMS_IOU) and default score threshold; how many
# people a real Keypoint R-CNN keeps at that default on a frame of one or two people, about.
BOX_NMS = 0.5
TORCHVISION_DEFAULT = 0.05
LOOSE_PEOPLE = 8
# The release layout of an ultralytics checkpoint (what its `strip_optimizer` leaves), for the YOLO stand-ins.
YOLO_RELEASE_KEYS = {"epoch": -1, "best_fitness": None, "ema": None, "updates": None, "optimizer": None}
VISIBLE_LOGIT = 4.0
# The calibrated class logit's standard deviation over a frame's proposals: wide enough that the few passing
# stand out as a real detector's do, so the counts hold on similar frames and at other sizes.
SPREAD = 3.0  # the YOLO stand-in's keypoints: visible with probability 0.98


@dataclass(frozen=True)
class StandinWeights:
    torch_home: Path  # use as $TORCH_HOME
    checkpoints: Path  # <torch_home>/hub/checkpoints, where torchvision and the Hopenet default look
    hopenet: Path  # the Hopenet file (official plain-state-dict layout), also for $HANDOVER_HOPENET_WEIGHTS
    files: dict[str, Path]  # registry name (weights.SPECS) -> its stand-in file


def yolo_available() -> bool:
    """Whether the optional ultralytics package (--profile yolo) is installed."""
    from handover_cli.errors import InputError
    from handover_cli.perception.yolo import import_ultralytics

    try:
        import_ultralytics()
    except InputError:
        return False
    return True


@contextlib.contextmanager
def unit_activations(model: torch.nn.Module) -> Iterator[None]:
    """While inside, the first forward pass scales every convolution and linear layer so that its output (less
    its bias) has unit standard deviation on that input (each layer is scaled before the next sees its output).
    Deep randomly initialised activations vanish (1e-7 at YOLO's heads, 1e-9 at the MobileNet detector's), which
    would give every proposal the same score; scaled, they vary as a trained model's."""
    done: set[int] = set()

    def rescale(layer, _inputs, output):
        if id(layer) in done or output.numel() < 2:  # a head with nothing to run on keeps its weights
            return output
        done.add(id(layer))
        bias = 0 if layer.bias is None else layer.bias.reshape(-1, *[1] * (output.dim() - 2))
        std = float((output - bias).std())
        if not std > 0:
            return output
        layer.weight.div_(std)
        return (output - bias) / std + bias

    layers = (torch.nn.Conv2d, torch.nn.Linear)
    hooks = [m.register_forward_hook(rescale) for m in model.modules() if isinstance(m, layers)]
    try:
        yield
    finally:
        for hook in hooks:
            hook.remove()


def write_yolo_standin(name: str, path: Path) -> None:
    """A random YOLO11n(-pose) in the layout of ultralytics' release files (the model pickled whole, in fp16),
    its activations scaled to unit size on `scene()`."""
    from handover_cli.perception.yolo import YOLO_CLASSES, build_yolo, letterbox

    model = build_yolo(name, 1 if name.endswith("-pose") else len(YOLO_CLASSES)).eval()
    with unit_activations(model), torch.inference_mode():
        model(letterbox([scene()], 640)[0])
    save_yolo(model, path)


def save_yolo(model: torch.nn.Module, path: Path) -> None:
    torch.save({**YOLO_RELEASE_KEYS, "model": model.half(), "date": "stand-in", "version": "stand-in"}, path)


def write_standin_weights(torch_home: Path, seed: int = 0) -> StandinWeights:
    """A few seconds: builds each architecture once (random init, seeded) and saves its state dict; the YOLO
    files only where the optional ultralytics package is installed."""
    checkpoints = Path(torch_home) / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True, exist_ok=True)
    files = {}
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        for name, spec in weights.SPECS.items():
            if not spec.perception:
                continue
            if name in weights.YOLO:
                if yolo_available():
                    files[name] = checkpoints / spec.file_name
                    write_yolo_standin(name, files[name])
                continue
            model = Hopenet() if spec is weights.HOPENET else spec.build()
            files[name] = checkpoints / spec.file_name
            torch.save(model.state_dict(), files[name])
    return StandinWeights(Path(torch_home), checkpoints, files["hopenet"], files)


# --- a typical frame -------------------------------------------------------------------------------


def scene(width: int = 640, height: int = 480, seed: int = 0, shift: int = 0) -> np.ndarray:
    """An RGB frame: a smooth coloured background with a little noise and, where the fixture is present, the
    astronaut (a real face) pasted in, moved `shift` px to the right. Frames of one `seed` with shifts a few px
    apart are like a clip's consecutive frames."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:height, 0:width]
    base = np.stack([xs / width * 200, ys / height * 200, np.full_like(xs, 40 + 10 * seed)], axis=2)
    image = Image.fromarray(np.clip(base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8))
    if ASTRONAUT.exists():
        side = min(width, height) * 5 // 8
        image.paste(Image.open(ASTRONAUT).convert("RGB").resize((side, side)), (width // 16 + shift, height // 5))
    return np.asarray(image)


# --- calibration -----------------------------------------------------------------------------------


def logit(p: float) -> float:
    return math.log(p / (1 - p))


def _kept(margins: torch.Tensor, boxes: torch.Tensor, iou: float, threshold: float) -> int:
    keep = margins > threshold
    return len(batched_nms(boxes[keep], margins[keep], torch.zeros(int(keep.sum()), dtype=torch.int64), iou))


def _threshold_for(frames: list[tuple[torch.Tensor, torch.Tensor]], iou: float, wanted: float) -> float:
    """The margin threshold that leaves `wanted` boxes per frame after NMS, on average over `frames` (each its
    proposals' margins and boxes): the pooled margins are searched (a higher threshold never keeps more)."""
    candidates = torch.cat([margins for margins, _ in frames]).sort(descending=True).values
    low, high = 0, len(candidates) - 1
    while low < high:
        middle = (low + high) // 2
        kept = sum(_kept(m, b, iou, float(candidates[middle]) - 1e-6) for m, b in frames) / len(frames)
        if kept >= wanted:
            high = middle
        else:
            low = middle + 1
    following = float(candidates[low + 1]) if low + 1 < len(candidates) else float(candidates[low]) - 2.0
    return (float(candidates[low]) + following) / 2


def _box_head(model: torch.nn.Module, image: np.ndarray, label: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per box-head proposal of `image` at CALIBRATION_SIDE: the label's logit without its bias, the
    log-sum-exp of the other classes' logits (score = sigmoid(logit - others)) and the label's box."""
    captured = {}
    heads = model.roi_heads
    original = heads.postprocess_detections

    def capture(class_logits, box_regression, proposals, image_shapes):
        captured.update(logits=class_logits, regression=box_regression, proposals=proposals, shapes=image_shapes)
        return original(class_logits, box_regression, proposals, image_shapes)

    heads.postprocess_detections = capture
    heads.score_thresh = 1.0  # nothing passes: the keypoint head is not run
    with torch.inference_mode():
        model([torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255])
    heads.postprocess_detections = original
    logits = captured["logits"].float()
    others = torch.cat([logits[:, :label], logits[:, label + 1 :]], dim=1).logsumexp(dim=1)
    boxes = heads.box_coder.decode(captured["regression"], captured["proposals"])[:, label]
    bias = float(heads.box_predictor.cls_score.bias[label].detach())
    return logits[:, label] - bias, others, clip_boxes_to_image(boxes, captured["shapes"][0])


def _spread_and_shift(
    frames: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
    iou: float,
    wanted: int,
    threshold: float,
    loose: tuple[float, int] | None = None,
) -> tuple[float, float]:
    """(k, b) such that `wanted` boxes per frame pass `threshold` after NMS with the scores
    sigmoid(k * value + b - others) of each frame's proposals (value, others, box), whose logits spread over
    SPREAD across the proposals; or, with `loose` = (threshold, count), spread so that `count` boxes pass that
    lower threshold (what torchvision's default 0.05 lets through, for a naive loop)."""
    std = max(float(torch.cat([values for values, _, _ in frames]).std()), 1e-12)

    def shift(k: float) -> float:
        return logit(threshold) - _threshold_for([(k * v - o, boxes) for v, o, boxes in frames], iou, wanted)

    def passing(k: float, low: float) -> float:
        b = shift(k)
        return sum(_kept(k * v - o + b, boxes, iou, logit(low)) for v, o, boxes in frames) / len(frames)

    k = SPREAD / std
    if loose is not None:  # a wider spread lets fewer through the lower threshold: bisect on log k
        low, count = loose
        small, large = math.log(k / 100), math.log(k * 100)
        for _ in range(20):
            middle = (small + large) / 2
            small, large = (middle, large) if passing(math.exp(middle), low) > count else (small, middle)
        k = math.exp(large)
    return k, shift(k)


def calibrate_box_head(
    path: Path,
    spec,
    images: list[np.ndarray],
    label: int,
    wanted: int,
    threshold: float,
    loose: tuple[float, int] | None = None,
) -> None:
    """Rewrite the stand-in at `path` so that `wanted` detections of `label` pass `threshold` per image (and
    `loose` = (threshold, count): that many pass a lower one)."""
    model = spec.build()
    model.load_state_dict(torch.load(path, weights_only=True))
    model.eval().transform.min_size, model.transform.max_size = (CALIBRATION_SIDE,), 4 * CALIBRATION_SIDE
    with unit_activations(model):  # the first frame's pass scales the layers and is captured scaled
        frames = [_box_head(model, images[0], label)]
    frames += [_box_head(model, image, label) for image in images[1:]]
    state = model.state_dict()
    k, b = _spread_and_shift(frames, BOX_NMS, wanted, threshold, loose)
    state["roi_heads.box_predictor.cls_score.weight"][label] *= k
    state["roi_heads.box_predictor.cls_score.bias"][label] = b
    torch.save(state, path)


def _yolo_logits(model: torch.nn.Module, image: np.ndarray, label: int, imgsz: int):
    """Per anchor of `image` at `imgsz`: the class logit before its final convolution's bias (each level has its
    own), nothing else to subtract (YOLO's scores are per-class sigmoids), and its box."""
    from handover_cli.perception.yolo import letterbox

    finals = [branch[-1] for branch in model.model[-1].cv3]
    captured = []
    hooks = [c.register_forward_hook(lambda c, i, out: captured.append(out[0, label] - c.bias[label])) for c in finals]
    with torch.inference_mode():
        prediction = model(letterbox([image], imgsz)[0])[0][0]
    for hook in hooks:
        hook.remove()
    values = torch.cat([level.flatten() for level in captured]).float()
    return values, torch.zeros_like(values), box_convert(prediction[:4].T, "cxcywh", "xyxy")


def calibrate_yolo(
    path: Path, name: str, images: list[np.ndarray], label: int, wanted: int, threshold: float, imgsz: int
) -> None:
    """Rewrite the YOLO stand-in at `path` so that `wanted` detections of class `label` pass `threshold` per
    image at `imgsz` (the pose model's keypoints all visible)."""
    from handover_cli.perception.yolo import NMS_IOU, load_yolo

    model = load_yolo(name, path).eval()
    finals = [branch[-1] for branch in model.model[-1].cv3]
    k, b = _spread_and_shift([_yolo_logits(model, image, label, imgsz) for image in images], NMS_IOU, wanted, threshold)
    with torch.no_grad():
        for conv in finals:
            conv.weight[label] *= k
            conv.bias[label] = b
        for branch in getattr(model.model[-1], "cv4", []):  # every keypoint visible, as a person facing the camera
            branch[-1].weight[2::3] = 0
            branch[-1].bias[2::3] = VISIBLE_LOGIT
    save_yolo(model, path)


def calibrate_standins(
    standin: StandinWeights,
    images: list[np.ndarray],
    *,
    people: int = 2,
    objects: int = 2,
    object_class: str = "apple",
    threshold: float = 0.85,
    realtime_threshold: float = 0.5,
    imgsz: int | None = None,
    people_above_default: int = LOOSE_PEOPLE,
) -> StandinWeights:
    """Set the stand-ins' heads so that `images` give `people` people and `objects` objects of `object_class` per
    frame on average at the default thresholds (`threshold` for the torchvision models, `realtime_threshold`
    for YOLO), and `people_above_default` people at torchvision's default 0.05 (a naive loop's). The torchvision
    models are calibrated on the first and last image (a pass each costs a second or more), YOLO on them all."""
    from handover_cli.perception.profiles import YOLO_SIZE
    from handover_cli.perception.yolo import YOLO_CLASSES

    ends = images[:1] + images[-1:] if len(images) > 1 else images
    imgsz = imgsz or YOLO_SIZE

    with torch.random.fork_rng():
        torch.manual_seed(0)
        for name in ("fasterrcnn_resnet50_fpn_v2", "fasterrcnn_mobilenet_v3_large_fpn"):
            label = COCO_CATEGORIES.index(object_class)
            calibrate_box_head(standin.files[name], weights.SPECS[name], ends, label, objects, threshold)
        name = "keypointrcnn_resnet50_fpn"
        loose = (TORCHVISION_DEFAULT, people_above_default)
        calibrate_box_head(standin.files[name], weights.SPECS[name], ends, PERSON_LABEL, people, threshold, loose)
        if "yolo11n" in standin.files:
            label = YOLO_CLASSES.index(object_class)
            calibrate_yolo(standin.files["yolo11n"], "yolo11n", images, label, objects, realtime_threshold, imgsz)
            calibrate_yolo(standin.files["yolo11n-pose"], "yolo11n-pose", images, 0, people, realtime_threshold, imgsz)
    return standin


def calibrated_standins(torch_home: Path, images: list[np.ndarray] | None = None, **counts) -> StandinWeights:
    """Stand-ins written and calibrated on `images` (default: `scene()`): the one helper benchmarks and
    speed-sensitive tests share."""
    images = images if images is not None else [scene()]
    return calibrate_standins(write_standin_weights(torch_home), images, **counts)
