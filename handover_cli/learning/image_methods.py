"""The paper's image baselines: end-to-end CNNs on the raw frames (`e2e-alexnet`, `e2e-resnet50`) and a ResNet-50
on the rendered skeleton image (`skeleton-resnet50`). Each is a `fit` of the method registry.

Settings come from `TrainConfig.extra` (see ImageSettings); seed, weight decay, device, threshold and the
no-object rule from the TrainConfig itself. Inputs are whole frames squashed to resolution x resolution (the person
may stand at the frame's edge, so nothing is cropped away at test time), decoded once per process and kept in memory
as uint8 tensors, so the splits of one `eval` share the decoding. With `freeze_backbone` the ImageNet backbone is a
fixed feature extractor: its features are computed once per image (also shared across splits) and only the final
linear layer is trained, which is what makes these baselines practical on a CPU. The methods and their settings
live in `image_settings`, the networks in `image_nets`, the pixels and cached features in `image_pixels`; this
module fits, predicts and writes and reads the checkpoints.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from handover_cli.console import Reporter
from handover_cli.devices import resolve_device
from handover_cli.errors import InputError
from handover_cli.learning.features import apply_no_object_rule, training_labels
from handover_cli.learning.image_nets import ImageClassifier, load_imagenet_backbone, normalise
from handover_cli.learning.image_pixels import PREDICT_BATCH, PixelSource, augmentation, backbone_features
from handover_cli.learning.image_settings import SPECS, ImageMethod, ImageSettings, settings_of
from handover_cli.learning.mlp import History, save_checkpoint
from handover_cli.schemas import DecisionChoice, FrameRecord, TrainConfig, checkpoint_stamp


class ImagePredictor:
    """A fitted image baseline. `image_root` is the folder the records' `file` paths are relative to: the training
    store's at fit time; set it (or pass `image_root=`) to predict on another store's frames."""

    decision: DecisionChoice | None = None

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
        config = TrainConfig.stored(checkpoint["config"])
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
        features = backbone_features(model, source, records, keys, f"{method.arch}:{weights_tag}", device, reporter)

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
