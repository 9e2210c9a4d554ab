"""Head pose: MTCNN finds the faces, Hopenet (Ruiz et al.) turns each enlarged face crop into yaw, pitch, roll."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torchvision.transforms.v2.functional as TF
from torch import nn
from torchvision.models.resnet import Bottleneck, ResNet

from handover_cli.config import FACE_PROB
from handover_cli.perception import weights
from handover_cli.perception.accel import channels_last, prepare
from handover_cli.perception.base import NotLoadedError, check_image, floats, inference, require_weights
from handover_cli.schemas import HeadPose, ModelInfo

NUM_BINS = 66  # 3-degree bins covering [-99, +99)
BIN_WIDTH = 3.0
ANGLE_OFFSET = -99.0
FACE_MARGIN = 0.2  # of the face box's width/height, added on every side
CROP_SIZE = 224
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# facenet-pytorch's default smallest face; MTCNN's image pyramid is empty (torch.cat of nothing) for an
# image whose shorter side is under it, and no face that size fits in one anyway.
MTCNN_MIN_FACE = 20
# The re-packaged layout (`{"params": state_dict}`) leaves out this vestigial layer.
FC_FINETUNE_KEYS = frozenset({"fc_finetune.weight", "fc_finetune.bias"})


class Hopenet(ResNet):
    """ResNet-50 with three 66-bin heads; `fc_finetune` is unused but present so the official files load strictly."""

    def __init__(self):
        super().__init__(Bottleneck, [3, 4, 6, 3])
        del self.fc
        features = 512 * Bottleneck.expansion
        self.fc_yaw = nn.Linear(features, NUM_BINS)
        self.fc_pitch = nn.Linear(features, NUM_BINS)
        self.fc_roll = nn.Linear(features, NUM_BINS)
        self.fc_finetune = nn.Linear(features + 3, 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        x = torch.flatten(self.avgpool(x), 1)
        return self.fc_yaw(x), self.fc_pitch(x), self.fc_roll(x)


def load_hopenet_state(model: Hopenet, path: Path) -> None:
    """The official plain state dict (strict), or the re-packaged `{"params": ...}` layout without fc_finetune."""
    data = weights.read_checkpoint(path, "Hopenet")
    if isinstance(data, dict) and "params" in data:
        weights.load_strict(model, data["params"], path, "Hopenet", allowed_missing=FC_FINETUNE_KEYS)
    else:
        weights.load_strict(model, data, path, "Hopenet")


def bins_to_degrees(logits: torch.Tensor) -> torch.Tensor:
    """(N, 66) bin logits -> (N,) degrees: the softmax-expected bin index, times 3, minus 99."""
    index = torch.arange(NUM_BINS, dtype=torch.float32, device=logits.device)
    return (torch.softmax(logits.float(), dim=1) * index).sum(dim=1) * BIN_WIDTH + ANGLE_OFFSET


def _span(low: float, high: float, size: int) -> tuple[int, int]:
    """Pixel range [start, stop) covering [low, high], clipped to [0, size), never empty."""
    start = min(max(0, math.floor(low)), size - 1)
    stop = max(min(size, math.ceil(high)), start + 1)
    return start, stop


def crop_box(box: Sequence[float], width: int, height: int, margin: float = FACE_MARGIN) -> tuple[int, int, int, int]:
    """The face box grown by `margin` of its width and height on every side, clipped to the image, in pixels."""
    x1, y1, x2, y2 = box
    dx, dy = margin * (x2 - x1), margin * (y2 - y1)
    left, right = _span(x1 - dx, x2 + dx, width)
    top, bottom = _span(y1 - dy, y2 + dy, height)
    return left, top, right, bottom


def face_tensor(image: np.ndarray, box: Sequence[float]) -> torch.Tensor:
    """Hopenet's input for one face: enlarged crop, shorter side resized to 224, centre 224x224, ImageNet-normalised."""
    left, top, right, bottom = crop_box(box, image.shape[1], image.shape[0])
    crop = torch.from_numpy(np.require(image[top:bottom, left:right], requirements=("C", "W"))).permute(2, 0, 1)
    crop = TF.center_crop(TF.resize(crop, [CROP_SIZE], antialias=True), [CROP_SIZE, CROP_SIZE])
    return TF.normalize(crop.float().div_(255), IMAGENET_MEAN, IMAGENET_STD)


class HeadPoseEstimator:
    """Every face with MTCNN probability >= `face_prob`, each with its Hopenet yaw, pitch and roll in degrees."""

    role = "headpose"

    def __init__(self, weights_path: Path | None = None, face_prob: float = FACE_PROB):
        self.weights_path = Path(weights_path) if weights_path is not None else None
        self.face_prob = float(face_prob)
        self.mtcnn = None
        self.model: nn.Module | None = None

    def models(self) -> list[ModelInfo]:
        path = weights.HOPENET.path(self.weights_path)
        return [
            ModelInfo(role="face", name="mtcnn", weights="facenet-pytorch"),
            ModelInfo(
                role="headpose",
                name="hopenet",
                weights="file",
                weights_file=str(path) if self.weights_path is not None else path.name,
            ),
        ]

    def missing_weights(self) -> list[str]:
        line = weights.HOPENET.missing_line(self.weights_path)
        return [line] if line else []

    def load(self, device: torch.device, precision: str) -> None:
        require_weights(self)
        from facenet_pytorch import MTCNN  # noqa: PLC0415 - heavy import, only when head pose actually runs

        model = Hopenet()
        load_hopenet_state(model, weights.HOPENET.path(self.weights_path))
        self.attach(MTCNN(keep_all=True, device=device), model, device, precision)

    def attach(self, mtcnn, model: nn.Module, device: torch.device, precision: str) -> None:
        """Use an already built face detector and Hopenet (also how tests plug in fakes)."""
        self.mtcnn = mtcnn
        self.model = prepare(model, device, precision, [model.fc_yaw, model.fc_pitch, model.fc_roll])
        self.device, self.precision = device, precision
        self.channels_last = channels_last(precision)

    def detect_faces(self, images: list[np.ndarray]) -> list[list[tuple[list[float], float]]]:
        """Per image, (box, probability) of each face >= face_prob. MTCNN batches images of equal size only;
        an image smaller than its smallest face has none."""
        faces: list[list[tuple[list[float], float]]] = [[] for _ in images]
        by_shape: dict[tuple[int, ...], list[int]] = {}
        smallest = getattr(self.mtcnn, "min_face_size", MTCNN_MIN_FACE)
        for index, image in enumerate(images):
            check_image(image)
            if min(image.shape[:2]) >= smallest:
                by_shape.setdefault(image.shape, []).append(index)
        for indices in by_shape.values():
            boxes, probs = self.mtcnn.detect(np.stack([images[i] for i in indices]))
            for index, image_boxes, image_probs in zip(indices, boxes, probs, strict=True):
                if image_boxes is None:
                    continue
                for box, prob in zip(
                    np.asarray(image_boxes, dtype=float), np.asarray(image_probs, dtype=float), strict=True
                ):
                    if prob >= self.face_prob:
                        faces[index].append(([float(v) for v in box], float(prob)))
        return faces

    def __call__(self, images: list[np.ndarray]) -> list[list[HeadPose]]:
        if self.model is None:
            raise NotLoadedError("HeadPoseEstimator.load() must be called first")
        if not images:
            return []
        with torch.inference_mode():
            faces = self.detect_faces(images)
        crops = [face_tensor(images[i], box) for i, image_faces in enumerate(faces) for box, _ in image_faces]
        if not crops:
            return [[] for _ in images]
        batch = torch.stack(crops).to(self.device)
        if self.channels_last:
            batch = batch.contiguous(memory_format=torch.channels_last)
        with inference(self.device, self.precision):
            yaw, pitch, roll = (floats(bins_to_degrees(logits)) for logits in self.model(batch))
        angles = iter(zip(yaw, pitch, roll, strict=True))
        return [
            [
                HeadPose(yaw=y, pitch=p, roll=r, box=box, score=prob)
                for (box, prob), (y, p, r) in zip(image_faces, angles, strict=False)
            ]
            for image_faces in faces
        ]
