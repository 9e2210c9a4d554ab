"""The paper's image baselines: end-to-end CNNs on the raw frames (`e2e-alexnet`, `e2e-resnet50`) and a ResNet-50
on the rendered skeleton image (`skeleton-resnet50`). Each is a `fit` of the method registry.

Settings come from `TrainConfig.extra` (see ImageSettings); seed, weight decay, device, threshold and the
no-object rule from the TrainConfig itself. Inputs are whole frames squashed to resolution x resolution (the person
may stand at the frame's edge, so nothing is cropped away at test time), decoded once per process and kept in memory
as uint8 tensors, so the splits of one `eval` share the decoding. With `freeze_backbone` the ImageNet backbone is a
fixed feature extractor: its features are computed once per image (also shared across splits) and only the final
linear layer is trained, which is what makes these baselines practical on a CPU.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError
from pydantic import ValidationError
from torch import nn
from torchvision.models import alexnet, resnet50
from torchvision.transforms import v2

from handover_cli.config import ImageSettings, option_error
from handover_cli.console import Reporter
from handover_cli.devices import resolve_device
from handover_cli.errors import InputError, MissingWeightsError, first_line
from handover_cli.learning.features import apply_no_object_rule, training_labels
from handover_cli.learning.mlp import History, save_checkpoint
from handover_cli.perception import weights as weight_registry
from handover_cli.render.skeleton_image import render_skeleton, source_size_of
from handover_cli.schemas import FrameRecord, TrainConfig, checkpoint_stamp

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PREDICT_BATCH = 64


@dataclass(frozen=True)
class ImageMethod:
    name: str
    arch: Literal["alexnet", "resnet50"]
    source: Literal["frame", "skeleton"]

    @property
    def flips(self) -> bool:
        # A mirrored handover is still a handover (either hand may offer), so flipping frames keeps the label. A
        # flipped skeleton image would put the left-limb colour on the wrong side: no rendering ever looks like
        # that, so skeleton images are never flipped.
        return self.source == "frame"


SPECS = {
    method.name: method
    for method in (
        ImageMethod("e2e-alexnet", "alexnet", "frame"),
        ImageMethod("e2e-resnet50", "resnet50", "frame"),
        ImageMethod("skeleton-resnet50", "resnet50", "skeleton"),
    )
}


def settings_of(method: ImageMethod, config: TrainConfig) -> ImageSettings:
    try:
        return ImageSettings.model_validate(config.extra)
    except ValidationError as err:
        problem = option_error(err)
        known = ", ".join(ImageSettings.model_fields)
        raise InputError(f"{method.name}: option {problem.line(repr(problem.field))} (options: {known})") from None


def parse_image_options(pairs: Sequence[str]) -> dict:
    """`["resolution=96", "pretrained=false", "source_size=640,480"]` -> a checked `TrainConfig.extra` dict."""
    extra: dict = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in ImageSettings.model_fields:
            known = ", ".join(ImageSettings.model_fields)
            raise InputError(f"--image-option {pair!r}: expected NAME=VALUE with NAME one of {known}")
        extra[name] = value.split(",") if name == "source_size" else (None if value.lower() == "none" else value)
    try:
        return ImageSettings.model_validate(extra).model_dump(include=set(extra))
    except ValidationError as err:
        raise InputError(f"--image-option {option_error(err)}") from None


# --- networks -------------------------------------------------------------------------------------------------


class ImageClassifier(nn.Module):
    """backbone (image -> feature vector) + head (Linear -> one logit)."""

    def __init__(self, arch: str):
        super().__init__()
        if arch == "alexnet":
            net = alexnet(weights=None)
            self.backbone = nn.Sequential(net.features, net.avgpool, nn.Flatten(), *net.classifier[:-1])
            self.head = nn.Linear(net.classifier[-1].in_features, 1)
        elif arch == "resnet50":
            net = resnet50(weights=None)
            self.backbone = nn.Sequential(*list(net.children())[:-1], nn.Flatten())
            self.head = nn.Linear(net.fc.in_features, 1)
        else:
            raise ValueError(f"unknown architecture {arch!r}")
        self.arch = arch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x)).squeeze(-1)


def imagenet_weights_path(arch: str) -> Path:
    return weight_registry.SPECS[arch].path()


def load_imagenet_backbone(model: ImageClassifier, method_name: str) -> None:
    """The torchvision ImageNet weights from the hub cache into the backbone; never downloads."""
    weights = weight_registry.SPECS[model.arch].weights
    path = imagenet_weights_path(model.arch)
    if not path.is_file():
        raise MissingWeightsError(
            [
                f"{path.name} ({weights}, for {method_name}) is missing: copy it to {path}, "
                f"run `handover models fetch {model.arch}` on a machine with network, "
                "or train from scratch with --no-pretrained (extra pretrained=false)"
            ]
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for a damaged file
        raise InputError(f"{path}: cannot be read as {weights} ({type(err).__name__}); replace the file") from err
    # The torchvision state dict names the whole net; ours splits it into backbone and head (the head is new).
    reference = alexnet(weights=None) if model.arch == "alexnet" else resnet50(weights=None)
    try:
        reference.load_state_dict(state)
    except RuntimeError as err:
        raise InputError(f"{path}: not {weights} ({first_line(err)}); replace the file") from err
    if model.arch == "alexnet":
        source = nn.Sequential(reference.features, reference.avgpool, nn.Flatten(), *reference.classifier[:-1])
    else:
        source = nn.Sequential(*list(reference.children())[:-1], nn.Flatten())
    model.backbone.load_state_dict(source.state_dict())


# --- pixels ---------------------------------------------------------------------------------------------------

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


def normalise(batch: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(IMAGENET_MEAN, device=batch.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=batch.device).view(1, 3, 1, 1)
    return (batch.float() / 255.0 - mean) / std


def augmentation(method: ImageMethod, settings: ImageSettings) -> Callable[[torch.Tensor], torch.Tensor] | None:
    if not settings.augment:
        return None
    steps: list[nn.Module] = [v2.RandomResizedCrop(settings.resolution, scale=(0.6, 1.0), antialias=True)]
    if method.flips:
        steps.append(v2.RandomHorizontalFlip())
    return v2.Compose(steps)


# --- predictor ------------------------------------------------------------------------------------------------


class ImagePredictor:
    """A fitted image baseline. `image_root` is the folder the records' `file` paths are relative to: the training
    store's at fit time; set it (or pass `image_root=`) to predict on another store's frames."""

    def __init__(
        self,
        method: ImageMethod,
        config: TrainConfig,
        settings: ImageSettings,
        model: ImageClassifier,
        image_root: Path | None = None,
        history: History | None = None,
    ):
        self.method = method
        self.config = config
        self.settings = settings
        self.model = model.eval()
        self.image_root = image_root
        self.history = history or History()  # what `train` reports and plots, as for the MLP

    def predict_proba(self, records: Sequence[FrameRecord], image_root: Path | None = None) -> np.ndarray:
        """P(handover) per record, float32 [n]; 0 where no object was detected when the no-object rule is on."""
        source = PixelSource(self.method, self.settings, image_root or self.image_root)
        keys = source.check(records)
        device = next(self.model.parameters()).device
        chunks = []
        with torch.no_grad():
            for start in range(0, len(records), PREDICT_BATCH):
                stop = start + PREDICT_BATCH
                batch = [source.pixels(r, k) for r, k in zip(records[start:stop], keys[start:stop], strict=True)]
                logits = self.model(normalise(torch.stack(batch).to(device)))
                chunks.append(torch.sigmoid(logits).float().cpu().numpy())
        probabilities = np.concatenate(chunks) if chunks else np.zeros(0, dtype=np.float32)
        return apply_no_object_rule(probabilities, records, self.config.no_object_rule)

    def checkpoint(self) -> dict:
        return {
            **checkpoint_stamp(),
            "method": self.method.name,
            "arch": self.method.arch,
            "source": self.method.source,
            "state_dict": {name: value.cpu() for name, value in self.model.state_dict().items()},
            "settings": self.settings.model_dump(),
            "threshold": self.config.threshold,
            "label_rule": {"positive": "handover", "no_object_rule": self.config.no_object_rule},
            "config": self.config.model_dump(),
            "train_loss": list(self.history.train_loss),
        }

    def save(self, run_dir: Path) -> None:
        save_checkpoint(self.checkpoint(), run_dir)

    @classmethod
    def from_checkpoint(cls, checkpoint: dict, run_dir: Path) -> ImagePredictor:
        """Rebuilds the whole network from the checkpoint: no ImageNet weights needed to predict."""
        del run_dir
        method = SPECS[checkpoint["method"]]
        model = ImageClassifier(method.arch)
        model.load_state_dict(checkpoint["state_dict"])
        config = TrainConfig.model_validate(checkpoint["config"])
        settings = ImageSettings.model_validate(checkpoint["settings"])
        history = History(train_loss=[float(value) for value in checkpoint["train_loss"]])
        return cls(method, config, settings, model, history=history)


# --- training -------------------------------------------------------------------------------------------------


def _device(config: TrainConfig) -> torch.device:
    """`auto` unless a device was asked for: TrainConfig's "cpu" default is the MLP's (bit-exact runs)."""
    return resolve_device(config.device if "device" in config.model_fields_set else "auto")


def _batches(n: int, batch_size: int, generator: torch.Generator) -> list[torch.Tensor]:
    """Shuffled batches; a trailing batch of one is dropped (batch norm cannot train on a single image)."""
    order = torch.randperm(n, generator=generator)
    batches = [order[start : start + batch_size] for start in range(0, n, batch_size)]
    return [batch for batch in batches if len(batch) > 1] or batches


def _backbone_features(
    model: ImageClassifier,
    source: PixelSource,
    records: Sequence[FrameRecord],
    keys: list[str],
    cache_tag: str,
    device: torch.device,
    reporter: Reporter,
) -> torch.Tensor:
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


def fit_image_method(
    name: str, records: Sequence[FrameRecord], config: TrainConfig, store_dir: Path, reporter: Reporter
) -> ImagePredictor:
    """Train image baseline `name` on `records` (status ok, labelled); same config and data -> same weights on the
    same machine and device."""
    method = SPECS[name]
    settings = settings_of(method, config)
    source = PixelSource(method, settings, store_dir)
    keys = source.check(records)
    labels = training_labels(records, config.no_object_rule)
    if len(np.unique(labels)) < 2:
        raise InputError("the training frames hold one class only (after the no-object rule); label both classes")
    device = _device(config)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    model = ImageClassifier(method.arch)
    if settings.pretrained:
        load_imagenet_backbone(model, name)
    model.to(device)
    y = torch.from_numpy(labels)
    loss_fn = nn.BCEWithLogitsLoss()
    trained = model.head if settings.freeze_backbone else model
    optimiser = torch.optim.Adam(trained.parameters(), lr=settings.learning_rate, weight_decay=config.weight_decay)
    losses = []
    batches_per_epoch = len(_batches(len(records), settings.batch_size, torch.Generator()))
    if settings.freeze_backbone:
        weights_tag = "imagenet" if settings.pretrained else f"scratch-seed{config.seed}"
        features = _backbone_features(model, source, records, keys, f"{method.arch}:{weights_tag}", device, reporter)

        def step(batch: torch.Tensor) -> torch.Tensor:
            return model.head(features[batch].to(device)).squeeze(-1)

    else:
        augment = augmentation(method, settings)

        def step(batch: torch.Tensor) -> torch.Tensor:
            images = [source.pixels(records[i], keys[i]) for i in batch.tolist()]
            if augment is not None:
                images = [augment(image) for image in images]
            return model(normalise(torch.stack(images).to(device)))

    description = f"training {name}" + (" (head only)" if settings.freeze_backbone else "")
    with reporter.progress(settings.epochs * batches_per_epoch, description, unit="batches") as advance:
        for _epoch in range(settings.epochs):
            trained.train()
            total, seen = 0.0, 0
            for batch in _batches(len(records), settings.batch_size, generator):
                optimiser.zero_grad()
                loss = loss_fn(step(batch), y[batch].to(device))
                loss.backward()
                optimiser.step()
                total += loss.item() * len(batch)
                seen += len(batch)
                advance()
            losses.append(total / seen)
    return ImagePredictor(method, config, settings, model, Path(store_dir), History(train_loss=losses))


IMAGE_FITS = {name: functools.partial(fit_image_method, name) for name in SPECS}
IMAGE_LOADERS = {name: ImagePredictor.from_checkpoint for name in SPECS}
