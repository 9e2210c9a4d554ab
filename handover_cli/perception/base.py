"""The seam between extraction and the models. A perception module (`PerceptionModule`) is anything that loads
once on a device in a precision (`fp32`, `bf16`, `fp16`) and then turns a batch of RGB uint8 HxWx3 arrays into
one result per image, in original-image pixels, as plain Python floats; extraction sees nothing else, so tests
pass fakes and a new model only has to keep this promise. The helpers here are the small tensor conversions
every module shares (images in, floats out, the precision context, the score threshold given to torchvision).
How the models themselves are prepared for inference, precision fixes and speed-ups, lives in `accel.py`."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from handover_cli.devices import PRECISIONS
from handover_cli.errors import InputError, MissingWeightsError
from handover_cli.schemas import ModelInfo

_AUTOCAST_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


@runtime_checkable
class PerceptionModule(Protocol):
    """Anything extraction can run: load once, then call on batches of RGB uint8 HxWx3 arrays.

    `__call__` returns one result per image, in original-image pixels, as plain Python floats. A head-pose module
    may instead read the keypoint module's results (`reads_keypoints = True` and `from_keypoints(people)`, as
    realtime's does); extraction hands it those.
    """

    role: str  # "object" | "keypoints" | "headpose"

    def models(self) -> list[ModelInfo]: ...

    def missing_weights(self) -> list[str]: ...

    def load(self, device: torch.device, precision: str) -> None: ...

    def __call__(self, images: list[np.ndarray]) -> list: ...


def require_weights(module: PerceptionModule) -> None:
    """Before a module loads: its missing weight files, one line each (MissingWeightsError, exit code 3)."""
    lines = module.missing_weights()
    if lines:
        raise MissingWeightsError(lines)


class NotLoadedError(RuntimeError):
    """A module was called before `load()`: a programming error, not a user error."""


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise InputError(f"unknown precision {precision!r}; use one of {', '.join(PRECISIONS)}")
    return precision


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bf16/fp16 autocast on the model's device; fp32 runs untouched."""
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=_AUTOCAST_DTYPES[precision])


@contextlib.contextmanager
def inference(device: torch.device, precision: str) -> Iterator[None]:
    with torch.inference_mode(), autocast(device, precision):
        yield


def check_image(image: np.ndarray) -> None:
    if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3):
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", type(image).__name__)
        raise ValueError(f"perception modules take RGB uint8 HxWx3 arrays, got shape {shape} dtype {dtype}")


def image_tensors(images: Sequence[np.ndarray], device: torch.device) -> list[torch.Tensor]:
    """RGB uint8 HxWx3 arrays -> float CHW tensors in [0, 1] on `device` (what torchvision detectors expect)."""
    tensors = []
    for image in images:
        check_image(image)
        tensor = torch.from_numpy(np.require(image, requirements=("C", "W"))).to(device, non_blocking=True)
        tensors.append(tensor.permute(2, 0, 1).float().div_(255))
    return tensors


def floats(tensor: torch.Tensor) -> list:
    """A tensor as (nested) plain Python floats, whatever precision it was computed in."""
    return tensor.detach().float().cpu().tolist()


def score_floor(threshold: float) -> float:
    """The value to give torchvision's `box_score_thresh` so that it keeps every score >= `threshold`.

    torchvision keeps `score > box_score_thresh`, comparing in float32; the largest float32 below the
    threshold makes that `>=`, and the modules then filter `score >= threshold` exactly in Python.
    """
    return float(np.nextafter(np.float32(threshold), np.float32(-np.inf)))
