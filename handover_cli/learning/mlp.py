"""The paper's classifier: an MLP (input -> hidden ReLU layers -> 1 logit, sigmoid, binary cross-entropy), its
input standardisation, a seeded and deterministic training loop with early stopping, and its checkpoint."""

from __future__ import annotations

import copy
import io
import itertools
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from handover_cli.console import Reporter
from handover_cli.devices import free_memory, resolve_device
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_bytes
from handover_cli.learning.features import ANGLE_SENTINEL, apply_no_object_rule, training_labels, training_weights
from handover_cli.learning.inputs import check_input_names, classifier_inputs, training_records
from handover_cli.schemas import DecisionChoice, FrameRecord, TrainConfig, checkpoint_stamp

CHECKPOINT = "model.pt"
PREDICT_BATCH = 4096
# Training may take at most this share of the memory the device has free: the rest of the machine keeps running.
MEMORY_SHARE = 0.5


def feature_checkpoint(method: str, config: TrainConfig, feature_names: Sequence[str], **weights) -> dict:
    """A feature method's checkpoint: the method's own `weights` entries and what every such checkpoint holds."""
    return {
        **checkpoint_stamp(),
        "method": method,
        **weights,
        "representation": config.representation,
        "feature_names": list(feature_names),
        "threshold": config.threshold,
        "label_rule": {"positive": "handover", "no_object_rule": config.no_object_rule},
        "config": config.model_dump(),
    }


def save_checkpoint(checkpoint: dict, run_dir: Path) -> None:
    """`run_dir/model.pt`, written atomically; every method's checkpoint holds only tensors and plain values, so it
    loads with `torch.load(weights_only=True)`."""
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    atomic_write_bytes(Path(run_dir) / CHECKPOINT, buffer.getvalue())


class MLP(nn.Module):
    def __init__(self, n_inputs: int, hidden: Sequence[int]):
        super().__init__()
        layers: list[nn.Module] = []
        width = n_inputs
        for size in hidden:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        layers.append(nn.Linear(width, 1))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits [n]; the probability is their sigmoid."""
        return self.layers(x).squeeze(-1)


@dataclass
class Standardiser:
    """Per-column (x - mean) / std fitted on training rows. A −999 sentinel is a missing value: it becomes the
    neutral 0 (the training mean) and the column gets a 0/1 missing flag appended, so the network sees
    "unknown" rather than an extreme number. Columns never missing in training get no flag."""

    mean: np.ndarray
    std: np.ndarray
    flagged: list[int]

    @classmethod
    def fit(cls, x: np.ndarray) -> Standardiser:
        missing = x == ANGLE_SENTINEL
        present = np.where(missing, np.nan, x.astype(np.float64))
        counts = (~missing).sum(axis=0)
        mean = np.zeros(x.shape[1])
        std = np.ones(x.shape[1])
        seen = counts > 0
        mean[seen] = np.nanmean(present[:, seen], axis=0)
        std[seen] = np.nanstd(present[:, seen], axis=0)
        std[std < 1e-6] = 1.0
        return cls(
            mean.astype(np.float32), std.astype(np.float32), [int(i) for i in np.flatnonzero(missing.any(axis=0))]
        )

    def transform(self, x: np.ndarray) -> np.ndarray:
        missing = x == ANGLE_SENTINEL
        scaled = np.where(missing, 0.0, (x - self.mean) / self.std)
        return np.concatenate([scaled, missing[:, self.flagged]], axis=1).astype(np.float32)

    def check(self, n_columns: int) -> None:
        """ValueError unless it standardises `n_columns` columns (a checkpoint's, before it is used)."""
        if not self.mean.shape == self.std.shape == (n_columns,):
            raise ValueError(f"normalisation mean and std must hold {n_columns} values, one per feature")
        if not all(0 <= index < n_columns for index in self.flagged):
            raise ValueError(f"normalisation.flagged holds a column outside 0..{n_columns - 1}")

    def to_dict(self) -> dict:
        return {"mean": torch.from_numpy(self.mean), "std": torch.from_numpy(self.std), "flagged": list(self.flagged)}

    @classmethod
    def from_dict(cls, data: dict) -> Standardiser:
        return cls(data["mean"].numpy(), data["std"].numpy(), [int(i) for i in data["flagged"]])


@dataclass
class History:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_accuracy: list[float] = field(default_factory=list)
    best_epoch: int | None = None
    val_keys: list[str] = field(default_factory=list)


@contextmanager
def fixed_threads(n: int = 1) -> Iterator[None]:
    """One intra-op thread while fitting and predicting: float sums then never depend on the machine's cores."""
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


MIN_VIDEOS_TO_VALIDATE_BY_VIDEO = 10


def validation_part(labels: np.ndarray, fraction: float, seed: int, groups: Sequence[str] | None = None) -> np.ndarray:
    """Boolean mask of a seeded validation part: stratified frames, or (with `groups`, the frames' video names)
    whole videos until `fraction` of the frames is reached. Empty when either part would lack a class."""
    mask = np.zeros(len(labels), dtype=bool)
    if fraction <= 0:
        return mask
    rng = np.random.default_rng([seed, 1])
    if groups is not None:
        names = np.asarray(groups)
        taken = 0
        for name in rng.permutation(sorted(set(groups))):
            if taken >= fraction * len(labels):
                break
            members = names == name
            mask |= members
            taken += int(members.sum())
        both = all(len(np.unique(labels[part])) == 2 for part in (mask, ~mask))
        return mask if both else np.zeros(len(labels), dtype=bool)
    for value in (0.0, 1.0):
        members = np.flatnonzero(labels == value)
        take = int(round(fraction * len(members)))
        if take < 1 or take >= len(members):
            return np.zeros(len(labels), dtype=bool)
        mask[rng.choice(members, size=take, replace=False)] = True
    return mask


def _mean_loss(model: MLP, x: torch.Tensor, y: torch.Tensor, loss_fn: nn.Module) -> tuple[float, torch.Tensor]:
    with torch.no_grad():
        logits = model(x)
        return loss_fn(logits, y).item(), logits


class MLPPredictor:
    """A fitted MLP with everything needed to use it: representation, standardisation, threshold, label rule."""

    method = "mlp"
    decision: DecisionChoice | None = None

    def __init__(
        self,
        config: TrainConfig,
        model: MLP,
        feature_names: list[str],
        standardiser: Standardiser | None,
        history: History | None = None,
    ):
        self.config = config
        self.model = model.eval()
        self.feature_names = feature_names
        self.standardiser = standardiser
        self.history = history or History()

    def inputs(self, records: Sequence[FrameRecord]) -> np.ndarray:
        x, _ = classifier_inputs(records, self.config)
        return self.standardiser.transform(x) if self.standardiser is not None else x

    def predict_proba(self, records: Sequence[FrameRecord]) -> np.ndarray:
        """P(handover) per record, float32 [n]; 0 where no object was detected when the no-object rule is on."""
        x = self.inputs(records)
        device = next(self.model.parameters()).device
        chunks = []
        with fixed_threads(), torch.no_grad():
            for start in range(0, len(x), PREDICT_BATCH):
                batch = torch.from_numpy(x[start : start + PREDICT_BATCH]).to(device)
                chunks.append(torch.sigmoid(self.model(batch)).cpu().numpy())
        probabilities = np.concatenate(chunks) if chunks else np.zeros(0, dtype=np.float32)
        return apply_no_object_rule(probabilities, records, self.config.no_object_rule)

    def checkpoint(self) -> dict:
        hidden = [layer.out_features for layer in self.model.layers if isinstance(layer, nn.Linear)][:-1]
        return feature_checkpoint(
            self.method,
            self.config,
            self.feature_names,
            state_dict={name: value.cpu() for name, value in self.model.state_dict().items()},
            model_args={"n_inputs": self.model.layers[0].in_features, "hidden": hidden},
            normalisation=self.standardiser.to_dict() if self.standardiser is not None else None,
        )

    def save(self, run_dir: Path) -> None:
        save_checkpoint(self.checkpoint(), run_dir)

    @classmethod
    def from_checkpoint(cls, checkpoint: dict, run_dir: Path) -> MLPPredictor:
        config = TrainConfig.stored(checkpoint["config"])
        args = checkpoint["model_args"]
        normalisation = checkpoint["normalisation"]
        standardiser = Standardiser.from_dict(normalisation) if normalisation is not None else None
        feature_names = list(checkpoint["feature_names"])
        _check_inputs(config, feature_names, standardiser, int(args["n_inputs"]))
        hidden = [int(size) for size in args["hidden"]]
        _check_layers(checkpoint["state_dict"], int(args["n_inputs"]), hidden)
        model = MLP(int(args["n_inputs"]), hidden)
        model.load_state_dict(checkpoint["state_dict"])
        return cls(config, model, feature_names, standardiser)


def _check_inputs(config: TrainConfig, names: list[str], standardiser: Standardiser | None, n_inputs: int) -> None:
    """The weights' input width is what the config's inputs and the standardiser make of a frame (ValueError)."""
    columns = check_input_names(config, names)
    flags = 0
    if standardiser is not None:
        standardiser.check(len(columns))
        flags = len(standardiser.flagged)
    if n_inputs != len(columns) + flags:
        expected = len(columns) + flags
        raise ValueError(
            f"model_args.n_inputs is {n_inputs} but representation {config.representation!r} gives {expected} inputs"
        )


def _check_layers(state_dict: dict, n_inputs: int, hidden: list[int]) -> None:
    """The weights hold the layers model_args names (ValueError), checked before the network is built: a damaged
    model_args naming huge layers would otherwise allocate them."""
    widths = [n_inputs, *hidden, 1]
    for index, (width, after) in enumerate(itertools.pairwise(widths)):
        name = f"layers.{2 * index}.weight"
        weight = state_dict.get(name)
        if not isinstance(weight, torch.Tensor) or tuple(weight.shape) != (after, width):
            raise ValueError(f"state_dict.{name} is not the {after} x {width} weights model_args.hidden names")


def training_bytes(n_inputs: int, hidden: Sequence[int], batch_size: int) -> int:
    """About the memory training an MLP takes: float32 weights with their gradients, Adam's two moments and the best
    epoch's copy, and the activations (and their gradients) of the larger of a training and a prediction batch."""
    widths = [n_inputs, *hidden, 1]
    parameters = sum(width * after + after for width, after in itertools.pairwise(widths))
    activations = 2 * max(batch_size, PREDICT_BATCH) * sum(widths)
    return 4 * (5 * parameters + activations)


def check_memory(n_inputs: int, config: TrainConfig, device: torch.device) -> None:
    """One line, before anything is allocated, where training would take more than MEMORY_SHARE of the free memory."""
    need, free = training_bytes(n_inputs, config.hidden, config.batch_size), free_memory(device)
    if free is not None and need > MEMORY_SHARE * free:
        raise InputError(
            f"--hidden {','.join(map(str, config.hidden))}: training this MLP needs about {_bytes(need)} of memory, "
            f"more than half of the {_bytes(free)} {device.type} has free; give smaller layers"
        )


def _bytes(n: int) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def _batch_loss(
    logits: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None, batch: torch.Tensor, loss_fn: nn.Module
) -> torch.Tensor:
    """The batch's mean loss, each frame weighted by its `training_weights` where any is not 1."""
    if weights is None:
        return loss_fn(logits, y)
    return nn.functional.binary_cross_entropy_with_logits(logits, y, weight=weights[batch])


def _train_network(
    config: TrainConfig,
    device: torch.device,
    fit: tuple[np.ndarray, np.ndarray, np.ndarray | None],
    val: tuple[np.ndarray, np.ndarray],
    history: History,
    reporter: Reporter,
) -> MLP:
    """The seeded epochs over the fitted part (x, y, weights), early-stopped on the held-out part (x, y) where
    there is one and `patience` is set: the best epoch's weights, the losses recorded in `history`."""
    (x_fit, y_fit, weights), (x_val, y_val) = fit, val
    with fixed_threads():
        torch.manual_seed(config.seed)
        generator = torch.Generator().manual_seed(config.seed)
        model = MLP(x_fit.shape[1], config.hidden).to(device)
        # fused: one kernel for all parameters, a third faster on CPU than the per-tensor loop, same numbers
        optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True)
        loss_fn = nn.BCEWithLogitsLoss()
        x_train, y_train = torch.from_numpy(x_fit).to(device), torch.from_numpy(y_fit).to(device)
        x_val, y_val = torch.from_numpy(x_val).to(device), torch.from_numpy(y_val).to(device)
        w_train = None if weights is None else torch.from_numpy(weights).to(device)
        best_loss, best_state, stale = float("inf"), None, 0
        with reporter.progress(config.epochs, f"training {config.representation} MLP", unit="epochs") as advance:
            for epoch in range(config.epochs):
                model.train()
                order = torch.randperm(len(x_train), generator=generator).to(device)
                total = 0.0
                for start in range(0, len(order), config.batch_size):
                    batch = order[start : start + config.batch_size]
                    optimiser.zero_grad()
                    loss = _batch_loss(model(x_train[batch]), y_train[batch], w_train, batch, loss_fn)
                    loss.backward()
                    optimiser.step()
                    total += loss.item() * len(batch)
                history.train_loss.append(total / len(order))
                if not math.isfinite(history.train_loss[-1]):
                    raise InputError(f"training diverged at epoch {epoch + 1} (the loss is not finite); lower --lr")
                advance()
                if not len(x_val):
                    continue
                model.eval()
                val_loss, logits = _mean_loss(model, x_val, y_val, loss_fn)
                history.val_loss.append(val_loss)
                history.val_accuracy.append(float(((logits > 0).float() == y_val).float().mean()))
                if config.patience <= 0:
                    continue
                if val_loss < best_loss:
                    best_loss, best_state, stale = val_loss, copy.deepcopy(model.state_dict()), 0
                    history.best_epoch = epoch + 1
                else:
                    stale += 1
                    if stale >= config.patience:
                        break
        if best_state is not None:
            model.load_state_dict(best_state)
    return model


def fit_mlp(records: Sequence[FrameRecord], config: TrainConfig, store_dir: Path, reporter: Reporter) -> MLPPredictor:
    """Train on `records` (status ok, labelled). Same config and records -> the same weights, bit for bit."""
    del store_dir  # features live in the records; image methods need the folder
    y = training_labels(records, config.no_object_rule)
    if len(np.unique(y)) < 2:
        raise InputError("the training frames hold one class only (after the no-object rule); label both classes")
    device = resolve_device(config.device)
    videos = [record.video_name for record in records]
    # With few videos, holding one out for early stopping costs more training data than it saves.
    by_video = config.val_split_by == "video" and len(set(videos)) >= MIN_VIDEOS_TO_VALIDATE_BY_VIDEO
    groups = videos if by_video else None
    val = validation_part(y, config.val_fraction, config.seed, groups)
    # Augmented copies join the fitted part only: early stopping is judged on real frames.
    fitted = training_records([record for record, held in zip(records, val, strict=True) if not held], config)
    x_fit, names = classifier_inputs(fitted, config)
    x_val, _ = classifier_inputs([record for record, held in zip(records, val, strict=True) if held], config)
    y_fit, y_val = training_labels(fitted, config.no_object_rule), y[val]
    weights = training_weights(fitted)
    standardiser = Standardiser.fit(x_fit) if config.standardize else None
    if standardiser is not None:
        x_fit, x_val = standardiser.transform(x_fit), standardiser.transform(x_val)
    history = History(val_keys=[record.key for record, held in zip(records, val, strict=True) if held])
    check_memory(x_fit.shape[1], config, device)
    model = _train_network(config, device, (x_fit, y_fit, weights), (x_val, y_val), history, reporter)
    return MLPPredictor(config, model.cpu(), names, standardiser, history)
