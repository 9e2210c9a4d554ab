"""`--profile yolo`'s object and keypoint models: ultralytics YOLO11n (COCO's 80 classes) and YOLO11n-pose
(people with the 17 COCO keypoints), run by this module: letterboxed to `imgsz` (the longer side, padded to a
multiple of 32), then each model's decoded output filtered by score and non-maximum suppression, in original pixels.

The architectures come from the yaml files the optional `ultralytics` package ships (AGPL-3.0, installed with
`pip install --no-deps`, see docs/perception.md); only its network modules are used, never its predictor, so it
downloads, installs and prints nothing. A release `.pt` file is a pickle of the whole model: it is read with
`weights.read_network_pickle`: it may name only the classes of the architecture built from the yaml (checked
before loading), each made bare and given its state, never constructed from the file's arguments; only its
tensors are kept, loaded strictly into that model.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image
from torch import nn
from torch._tensor_str import PRINT_OPTS
from torchvision.ops import batched_nms, box_convert

from handover_cli.errors import InputError, first_line
from handover_cli.perception import weights
from handover_cli.perception.base import (
    NotLoadedError,
    check_image,
    check_precision,
    floats,
    inference,
    require_weights,
)
from handover_cli.perception.profiles import YOLO_SIZE
from handover_cli.schemas import KeypointDetection, ModelInfo, ObjectDetection
from handover_cli.vocab import COCO_CATEGORIES, PLACEHOLDERS

ULTRALYTICS_VERSION = "8.4.190"
INSTALL = f"pip install --no-deps ultralytics=={ULTRALYTICS_VERSION} pyyaml"
YAML = {"yolo11n": "yolo11n.yaml", "yolo11n-pose": "yolo11n-pose.yaml"}
# COCO's 80 detection classes in YOLO's order: torchvision's 91 ids without the background and the unused ids.
YOLO_CLASSES = [name for name in COCO_CATEGORIES if name not in PLACEHOLDERS]
NUM_CLASSES = {"yolo11n": len(YOLO_CLASSES), "yolo11n-pose": 1}  # the release files'; the pose model's is a person
STRIDE = 32
PAD_VALUE = 114  # ultralytics' letterbox grey
NMS_IOU = 0.7  # ultralytics' default for prediction
MAX_DETECTIONS = 100  # as torchvision's detectors keep
LOGIT_CLIP = 1e-6  # keypoint visibilities are stored as logits; 0 and 1 would be infinite


def import_ultralytics():
    """The ultralytics network modules, imported quietly and offline, with what the import changes for the whole
    process put back: it patches `PIL.Image.open` (to pip-install a HEIF plugin when an image is not
    recognised) and `torch.save`, sets OpenCV to one thread, numpy's and torch's print options and environment
    variables, and logs on stdout (kept for machine-readable output)."""
    if "ultralytics.nn.tasks" in sys.modules:
        return sys.modules["ultralytics.nn.tasks"]
    environment = dict(os.environ)
    saved = (Image.open, torch.save, cv2.getNumThreads(), np.get_printoptions(), dict(vars(PRINT_OPTS)))
    os.environ.setdefault("YOLO_VERBOSE", "False")  # read once, at import
    os.environ.setdefault("YOLO_OFFLINE", "True")  # no DNS probe, no telemetry
    try:
        with contextlib.redirect_stdout(sys.stderr):
            return importlib.import_module("ultralytics.nn.tasks")
    except ImportError as err:
        raise InputError(
            f"--profile yolo needs the optional ultralytics package (AGPL-3.0), which is not installed "
            f"({first_line(err)}); run `{INSTALL}` (see docs/perception.md)"
        ) from err
    finally:
        Image.open, torch.save = saved[0], saved[1]
        cv2.setNumThreads(saved[2])
        np.set_printoptions(**saved[3])
        torch.set_printoptions(**saved[4])
        os.environ.clear()
        os.environ.update(environment)


def build_yolo(name: str, num_classes: int) -> nn.Module:
    """The exact architecture of `name` from the yaml ultralytics ships, randomly initialised; nothing downloads."""
    tasks = import_ultralytics()
    kind = tasks.PoseModel if name.endswith("-pose") else tasks.DetectionModel
    with contextlib.redirect_stdout(sys.stderr):
        return kind(YAML[name], nc=num_classes, verbose=False)


def network_classes(model: nn.Module) -> dict[str, type]:
    """The classes `model` is made of, by the names a pickle gives them: all a release file of it may name."""
    return {f"{kind.__module__}.{kind.__qualname__}": kind for kind in {type(module) for module in model.modules()}}


def read_yolo_state(path: Path, name: str, model: nn.Module) -> dict[str, torch.Tensor]:
    """A release file of `model`'s architecture: its tensors (float32), read as data (see the module's docstring)."""
    data = weights.read_network_pickle(path, name, network_classes(model))
    try:
        network = (data.get("ema") or data.get("model")) if isinstance(data, dict) else None
        state = {key: value.float() for key, value in network.state_dict().items()}
    except Exception as err:  # a bare object the file made without its state, or no network at all
        raise InputError(
            f"{path}: not {name} weights (expected an ultralytics checkpoint with a model); fetch it again with "
            f"`handover models fetch {name}`"
        ) from err
    return state


def load_yolo(name: str, path: Path) -> nn.Module:
    model = build_yolo(name, NUM_CLASSES[name])
    weights.load_strict(model, read_yolo_state(path, name, model), path, name)
    return model


def letterbox(images: list[np.ndarray], imgsz: int) -> tuple[torch.Tensor, list[float]]:
    """The batch as one float tensor: each image scaled so its longer side is `imgsz`, placed top-left on grey,
    padded to a common size that is a multiple of 32; and each image's scale."""
    scales, resized = [], []
    for image in images:
        check_image(image)
        height, width = image.shape[:2]
        scale = imgsz / max(height, width)
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        resized.append(image if size == (width, height) else cv2.resize(image, size, interpolation=cv2.INTER_LINEAR))
        scales.append(scale)
    height = math.ceil(max(image.shape[0] for image in resized) / STRIDE) * STRIDE
    width = math.ceil(max(image.shape[1] for image in resized) / STRIDE) * STRIDE
    batch = np.full((len(images), height, width, 3), PAD_VALUE, dtype=np.uint8)
    for index, image in enumerate(resized):
        batch[index, : image.shape[0], : image.shape[1]] = image
    return torch.from_numpy(batch).permute(0, 3, 1, 2).float().div_(255), scales


def _clip(boxes: torch.Tensor, image: np.ndarray) -> torch.Tensor:
    height, width = image.shape[:2]
    boxes[:, 0::2] = boxes[:, 0::2].clamp(0, width)
    boxes[:, 1::2] = boxes[:, 1::2].clamp(0, height)
    return boxes


class _Yolo:
    """What the two YOLO modules share: weights, loading, the letterboxed forward pass."""

    name: str
    role: str

    def __init__(self, imgsz: int = YOLO_SIZE):
        if imgsz < STRIDE:
            raise InputError(f"--max-size {imgsz}: too small for YOLO; give at least {STRIDE}")
        self.spec = weights.SPECS[self.name]
        self.imgsz = int(imgsz)
        self.model: nn.Module | None = None

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role=self.role, name=self.name, weights="ultralytics", weights_file=self.spec.file_name)]

    def missing_weights(self) -> list[str]:
        return self.spec.missing_lines()

    def load(self, device: torch.device, precision: str) -> None:
        require_weights(self)
        self.attach(load_yolo(self.name, self.spec.path()), device, precision)

    def attach(self, model: nn.Module, device: torch.device, precision: str) -> None:
        """Use an already built ultralytics model (also how tests plug in stand-ins): batch norms fused, eval."""
        check_precision(precision)
        with contextlib.redirect_stdout(sys.stderr):
            model = model.fuse(verbose=False) if hasattr(model, "fuse") else model
        self.model = model.eval().requires_grad_(False).to(device)
        if precision != "fp32":
            self.model.to(memory_format=torch.channels_last)
        self.device, self.precision = device, precision

    def forward(self, images: list[np.ndarray]) -> tuple[torch.Tensor, list[float]]:
        """(batch, 4 box + classes (+ 51 keypoint) values, anchors) in letterboxed pixels, float32."""
        if self.model is None:
            raise NotLoadedError(f"{type(self).__name__}.load() must be called first")
        batch, scales = letterbox(images, self.imgsz)
        batch = batch.to(self.device)
        if self.precision != "fp32":
            batch = batch.contiguous(memory_format=torch.channels_last)
        with inference(self.device, self.precision):
            output = self.model(batch)
        return (output[0] if isinstance(output, tuple) else output).float(), scales


class YoloObjectDetector(_Yolo):
    """YOLO11n: every detection of the chosen classes with score >= `score`, one class per box (its best)."""

    name, role = "yolo11n", "object"

    def __init__(self, classes: list[str], score: float = 0.5, imgsz: int = YOLO_SIZE):
        super().__init__(imgsz)
        self.classes, self.score = list(classes), float(score)
        self.wanted = torch.tensor([YOLO_CLASSES.index(name) for name in self.classes], dtype=torch.int64)

    def __call__(self, images: list[np.ndarray]) -> list[ObjectDetection]:
        if not images:
            return []
        output, scales = self.forward(images)
        results = []
        for image, scale, prediction in zip(images, scales, output, strict=True):
            scores, labels = prediction[4:][self.wanted.to(prediction.device)].max(dim=0)
            keep = scores >= self.score
            boxes = box_convert(prediction[:4, keep].T, "cxcywh", "xyxy") / scale
            scores, labels = scores[keep], self.wanted.to(labels.device)[labels[keep]]
            kept = batched_nms(boxes, scores, labels, NMS_IOU)[:MAX_DETECTIONS]
            results.append(
                ObjectDetection(
                    pred_boxes=floats(_clip(boxes[kept], image)),
                    scores=floats(scores[kept]),
                    labels=[YOLO_CLASSES[i] for i in labels[kept].tolist()],
                )
            )
        return results


class YoloPoseDetector(_Yolo):
    """YOLO11n-pose: every person with score >= `score`, keypoints as [x, y, logit of YOLO's visibility]."""

    name, role = "yolo11n-pose", "keypoints"

    def __init__(self, score: float = 0.5, imgsz: int = YOLO_SIZE):
        super().__init__(imgsz)
        self.score = float(score)

    def __call__(self, images: list[np.ndarray]) -> list[KeypointDetection]:
        if not images:
            return []
        output, scales = self.forward(images)
        results = []
        for image, scale, prediction in zip(images, scales, output, strict=True):
            scores = prediction[4]
            keep = scores >= self.score
            boxes = box_convert(prediction[:4, keep].T, "cxcywh", "xyxy") / scale
            scores, points = scores[keep], prediction[5:, keep].T.reshape(-1, 17, 3)
            kept = batched_nms(boxes, scores, torch.zeros_like(scores, dtype=torch.int64), NMS_IOU)[:MAX_DETECTIONS]
            points = points[kept]
            xy = points[..., :2] / scale
            visible = torch.logit(points[..., 2], eps=LOGIT_CLIP)
            results.append(
                KeypointDetection(
                    pred_boxes=floats(_clip(boxes[kept], image)),
                    scores=floats(scores[kept]),
                    pred_keypoints=floats(torch.cat([xy, visible[..., None]], dim=2)),
                )
            )
        return results
