"""The classifiers `train` and `eval` can fit, by name, and loading a trained one back from its run folder.

A method is `fit(train_records, config, store_dir, reporter) -> Predictor`; its predictor saves `model.pt` (a
dict loadable with `torch.load(weights_only=True)`) whose "method" entry picks the loader in LOADERS. Every fit in
METHODS decides as `train` does (the window and rule chosen where "auto", the window applied), and every load
applies the window the checkpoint holds, so a model fits, saves and loads back the same whoever calls them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from pydantic import ValidationError

from handover_cli import __version__
from handover_cli.console import Reporter
from handover_cli.errors import InputError, first_line
from handover_cli.io.store import first_problem
from handover_cli.learning.decisions import fit_decided
from handover_cli.learning.image_settings import SPECS as IMAGE_SPECS
from handover_cli.learning.mlp import CHECKPOINT, History, MLPPredictor, fit_mlp
from handover_cli.learning.sklearn_methods import SKLEARN_FITS, SKLEARN_LOADERS
from handover_cli.learning.splits import SPLITS_FILE
from handover_cli.learning.windows import windowed
from handover_cli.schemas import CHECKPOINT_FORMAT, CheckpointHeader, DecisionChoice, FrameRecord, TrainConfig


class Predictor(Protocol):
    config: TrainConfig
    # What `train` reports and plots: the epochs' losses (none for a method without epochs), the frames held out.
    history: History
    # The window and rule chosen in the fit (`decisions.fit_decided`); None where none was chosen, or once loaded.
    decision: DecisionChoice | None

    def predict_proba(self, records: Sequence[FrameRecord]) -> np.ndarray:
        """P(handover) per record, float32 [n]; 0 where no object was detected when config.no_object_rule."""
        ...

    def save(self, run_dir: Path) -> None:
        """Write `run_dir/model.pt` with a "method" entry naming a key of LOADERS."""
        ...


Fit = Callable[[Sequence[FrameRecord], TrainConfig, Path, Reporter], Predictor]


def decided(name: str) -> Fit:
    """The fit of method `name` that decides as `train` does (`decisions.fit_decided`) over `BARE_FITS[name]`."""

    @functools.wraps(BARE_FITS[name])
    def fit(records: Sequence[FrameRecord], config: TrainConfig, store_dir: Path, reporter: Reporter):
        return fit_decided(records, config, BARE_FITS[name], Path(store_dir), reporter)

    return fit


def _image_method(name: str, table: str) -> Callable:
    """Image method `name`'s entry of `image_methods.<table>`, imported at its first call: the image networks import
    torchvision, about 3 s, which the feature methods never need."""

    def call(*args):
        from handover_cli.learning import image_methods

        return getattr(image_methods, table)[name](*args)

    return call


IMAGE_FITS: dict[str, Callable] = {name: _image_method(name, "IMAGE_FITS") for name in IMAGE_SPECS}
IMAGE_LOADERS: dict[str, Callable] = {name: _image_method(name, "IMAGE_LOADERS") for name in IMAGE_SPECS}
# The methods' own fits (the config's window and rule as given, "auto" unresolved), and the fits every caller uses.
BARE_FITS: dict[str, Fit] = {"mlp": fit_mlp, **SKLEARN_FITS, **IMAGE_FITS}
METHODS: dict[str, Fit] = {name: decided(name) for name in BARE_FITS}
# checkpoint dict, run folder -> predictor
LOADERS: dict[str, Callable[[dict, Path], Predictor]] = {
    "mlp": MLPPredictor.from_checkpoint,
    **SKLEARN_LOADERS,
    **IMAGE_LOADERS,
}
# Methods that read the frames' pixels, not a feature representation: `eval` fits them once per split and
# records their representation as "image".
IMAGE_METHODS: set[str] = set(IMAGE_FITS)


def load_predictor(run_dir: Path) -> Predictor:
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT
    if not path.is_file():
        if (run_dir / SPLITS_FILE).is_file():
            raise InputError(
                f"{run_dir}: holds `handover eval`'s {SPLITS_FILE}, not a trained model; give the -o folder of "
                "`handover train`"
            )
        raise InputError(f"{path}: no trained model here; train one with `handover train FEATS -o {run_dir}`")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for a damaged file
        raise InputError(f"{path}: not a readable checkpoint ({type(err).__name__}); train the model again") from err
    # A missing format is damage (below); another one is a checkpoint of another toolkit version.
    if isinstance(checkpoint, dict) and checkpoint.get("format", CHECKPOINT_FORMAT) != CHECKPOINT_FORMAT:
        raise InputError(_format_message(path, checkpoint))
    method = checkpoint.get("method") if isinstance(checkpoint, dict) else None
    if method not in LOADERS:
        raise InputError(f"{path}: checkpoint of unknown method {method!r}; known: {', '.join(LOADERS)}")
    try:
        CheckpointHeader.model_validate(checkpoint)
        _check_finite(checkpoint)
        return windowed(LOADERS[method](checkpoint, run_dir))
    except ValidationError as err:
        raise InputError(f"{path}: damaged {method} checkpoint ({first_problem(err)}); train it again") from err
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as err:
        raise InputError(
            f"{path}: damaged {method} checkpoint ({type(err).__name__}: {first_line(err)}); train it again"
        ) from err


def _format_message(path: Path, checkpoint: dict) -> str:
    found, version = checkpoint.get("format"), checkpoint.get("toolkit_version")
    # Every version writes a whole number, and this one writes CHECKPOINT_FORMAT: anything else is damage.
    if type(found) is not int or version == __version__:
        return (
            f"{path}: damaged checkpoint (format {found!r} is not the format number {CHECKPOINT_FORMAT} that "
            f"handover {__version__} writes); train the model again"
        )
    writer = f"handover {version}" if isinstance(version, str) else "an unknown version"
    return (
        f"{path}: checkpoint format {checkpoint.get('format')!r} was written by {writer}; handover {__version__} "
        f"reads format {CHECKPOINT_FORMAT}: load it with the version that wrote it, or train the model again"
    )


def _check_finite(value, where: str = "checkpoint") -> None:
    """Every float tensor of any method's checkpoint is finite: one NaN weight makes every probability NaN."""
    if isinstance(value, dict):
        for name, item in value.items():
            _check_finite(item, f"{where}.{name}")
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _check_finite(item, f"{where}.{index}")
    elif isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
        raise ValueError(f"{where} holds NaN or infinite values")
