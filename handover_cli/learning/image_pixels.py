"""What an image baseline sees: each record's pixels as a uint8 CHW tensor at the method's resolution, a decoded
frame (the whole frame squashed to a square, so nothing is cropped away at test time) or a rendered skeleton, kept
in memory per process so the splits of one `eval` decode once, beside the frozen-backbone features; and the
training augmentation (random resized crop, plus a flip for frames only).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError
from torch import nn
from torchvision.transforms import v2

from handover_cli.console import Reporter
from handover_cli.errors import InputError
from handover_cli.learning.image_nets import ImageClassifier, normalise
from handover_cli.learning.image_settings import ImageMethod, ImageSettings
from handover_cli.render.skeleton_image import render_skeleton, source_size_of
from handover_cli.schemas import FrameRecord

# Images per forward pass where nothing trains (backbone features, prediction).
PREDICT_BATCH = 64

# Decoded inputs and frozen-backbone features, by source key: shared by the splits of one process.
_PIXELS: dict[str, torch.Tensor] = {}
_FEATURES: dict[str, torch.Tensor] = {}


def clear_caches() -> None:
    _PIXELS.clear()
    _FEATURES.clear()


def image_path(record: FrameRecord, image_root: Path | None, method_name: str) -> Path:
    if record.file is None:
        raise InputError(
            f"frame {record.key}: the record has no image file (legacy store); {method_name} needs the frames: "
            "run `handover extract` on them, or use mlp or skeleton-resnet50"
        )
    if image_root is None:
        raise InputError(f"{method_name}: no folder to find frame {record.key}'s image {record.file!r} in")
    path = Path(image_root) / record.file
    if not path.is_file():
        raise InputError(f"{path}: image of frame {record.key} is missing; restore it or re-extract the store")
    return path


class PixelSource:
    """uint8 CHW tensors at `size` for records: decoded frames, or rendered skeletons."""

    def __init__(self, method: ImageMethod, settings: ImageSettings, image_root: Path | None):
        self.method = method
        self.size = settings.resolution
        self.source_size = tuple(settings.source_size) if settings.source_size else None
        self.image_root = image_root

    def check(self, records: Sequence[FrameRecord]) -> list[str]:
        """Every record's source key; raises before any work when one is unusable."""
        return [self._key(record) for record in records]

    def _key(self, record: FrameRecord) -> str:
        if self.method.source == "frame":
            path = image_path(record, self.image_root, self.method.name).resolve()
            return f"frame:{path}:{path.stat().st_mtime_ns}:{self.size}"
        detections = record.model_dump_json(include={"object_detection", "keypoint_detection", "head_pose_estimation"})
        source_size_of(record, self.source_size)  # raises for a legacy record without a size
        digest = hashlib.sha1(f"{detections}{record.width}{record.height}{self.source_size}".encode()).hexdigest()
        return f"skeleton:{digest}:{self.size}"

    def pixels(self, record: FrameRecord, key: str) -> torch.Tensor:
        if key not in _PIXELS:
            _PIXELS[key] = torch.from_numpy(self._array(record)).permute(2, 0, 1).contiguous()
        return _PIXELS[key]

    def _array(self, record: FrameRecord) -> np.ndarray:
        if self.method.source == "skeleton":
            return render_skeleton(record, self.size, self.source_size)
        path = image_path(record, self.image_root, self.method.name)
        try:
            with Image.open(path) as image:
                image = ImageOps.exif_transpose(image).convert("RGB")
                return np.array(image.resize((self.size, self.size), Image.Resampling.BILINEAR))
        except (UnidentifiedImageError, OSError) as err:
            raise InputError(f"{path}: cannot decode the image of frame {record.key} ({err})") from err


def augmentation(method: ImageMethod, settings: ImageSettings) -> Callable[[torch.Tensor], torch.Tensor] | None:
    if not settings.augment:
        return None
    steps: list[nn.Module] = [v2.RandomResizedCrop(settings.resolution, scale=(0.6, 1.0), antialias=True)]
    if method.flips:
        steps.append(v2.RandomHorizontalFlip())
    return v2.Compose(steps)


def backbone_features(
    model: ImageClassifier,
    source: PixelSource,
    records: Sequence[FrameRecord],
    keys: list[str],
    cache_tag: str,
    device: torch.device,
    reporter: Reporter,
) -> torch.Tensor:
    """The backbone's feature vector of each record, computed once per image and weights (`cache_tag`)."""
    todo = [i for i, key in enumerate(keys) if f"{cache_tag}|{key}" not in _FEATURES]
    model.eval()
    with torch.no_grad(), reporter.progress(len(todo), f"{source.method.name}: backbone features") as advance:
        for start in range(0, len(todo), PREDICT_BATCH):
            chunk = todo[start : start + PREDICT_BATCH]
            batch = torch.stack([source.pixels(records[i], keys[i]) for i in chunk]).to(device)
            for i, row in zip(chunk, model.backbone(normalise(batch)).cpu(), strict=True):
                _FEATURES[f"{cache_tag}|{keys[i]}"] = row
            advance(len(chunk))
    return torch.stack([_FEATURES[f"{cache_tag}|{key}"] for key in keys])
