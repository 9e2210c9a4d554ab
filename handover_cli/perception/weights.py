"""The weight registry: model name -> architecture builder, weights enum, file name, URL and lookup path.

torchvision weights are looked up exactly where torchvision itself looks
(`torch.hub.get_dir()/checkpoints/<file name of the weights URL>`, i.e. `$TORCH_HOME/hub/checkpoints`);
Hopenet at an explicit path, else `$HANDOVER_HOPENET_WEIGHTS`, else the same checkpoints folder; the
ultralytics YOLO files of `--profile yolo` in the same checkpoints folder under their release names.
Nothing here touches the network except `fetch`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import socket
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import torch
from torch import nn
from torchvision.models import AlexNet_Weights, ResNet50_Weights, WeightsEnum
from torchvision.models.detection import (
    FasterRCNN_MobileNet_V3_Large_FPN_Weights,
    FasterRCNN_ResNet50_FPN_V2_Weights,
    KeypointRCNN_ResNet50_FPN_Weights,
    fasterrcnn_mobilenet_v3_large_fpn,
    fasterrcnn_resnet50_fpn_v2,
    keypointrcnn_resnet50_fpn,
)
from torchvision.ops import FrozenBatchNorm2d

from handover_cli.errors import HandoverError, InputError, MissingWeightsError, first_line
from handover_cli.io.store import atomic_path

HOPENET_FILE = "hopenet_robust_alpha1.pkl"
HOPENET_ENV = "HANDOVER_HOPENET_WEIGHTS"
# The longest `models fetch` waits for a server to answer or send more (as `datasets fetch`'s urllib timeout).
DOWNLOAD_WAIT_S = 60.0
# The official deep-head-pose release (natanielruiz/deep-head-pose README) is this Google Drive file.
HOPENET_URL = (
    "https://drive.usercontent.google.com/download?id=1m25PrSE7g9D2q2XJVMR6IA7RaCvWSzCR&export=download&confirm=t"
)
# Where ultralytics itself downloads its YOLO11 release weights from (AGPL-3.0, like the package).
YOLO_RELEASE = "https://github.com/ultralytics/assets/releases/download/v8.3.0/"


def checkpoints_dir() -> Path:
    """torchvision's cache folder, resolved now (TORCH_HOME may change between calls)."""
    return Path(torch.hub.get_dir()) / "checkpoints"


def _freeze_batchnorm(module: nn.Module, eps: float) -> None:
    """Swap every BatchNorm2d for FrozenBatchNorm2d, as torchvision's builders do when given pretrained weights."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, FrozenBatchNorm2d(child.num_features, eps=eps))
        else:
            _freeze_batchnorm(child, eps)


def _resnet50_fpn_v2(num_classes: int, **kwargs) -> nn.Module:
    return fasterrcnn_resnet50_fpn_v2(weights=None, weights_backbone=None, num_classes=num_classes, **kwargs)


def _mobilenet_v3_fpn(num_classes: int, **kwargs) -> nn.Module:
    model = fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=num_classes, **kwargs)
    _freeze_batchnorm(model.backbone.body, eps=1e-5)
    return model


def _keypoint_rcnn(num_classes: int, **kwargs) -> nn.Module:
    model = keypointrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, num_classes=num_classes, num_keypoints=17, **kwargs
    )
    # torchvision sets eps=0 on the frozen batch norms for these COCO_V1 weights (`overwrite_eps`).
    _freeze_batchnorm(model.backbone.body, eps=0.0)
    return model


@dataclass(frozen=True)
class WeightSpec:
    """One model's weights. `builder(num_classes, **kwargs)` makes the architecture those weights fit,
    without loading anything (torchvision's own builders would load with `weights_only=False`). A spec without a
    torchvision `weights` enum names its own `source` URL and `file`. `profiles`: the `--profile`s that use it
    (a plain `models fetch` fetches those of accurate and fast)."""

    name: str
    role: str
    summary: str
    weights: WeightsEnum | None = None
    builder: Callable[..., nn.Module] | None = None
    source: str | None = None
    file: str | None = None
    profiles: tuple[str, ...] = ()

    @property
    def perception(self) -> bool:
        """Needed by `extract`: written as stand-ins for tests, fetched by a plain `models fetch`."""
        return self.role != "baseline"

    @property
    def url(self) -> str:
        return self.weights.url if self.weights is not None else self.source

    @property
    def file_name(self) -> str:
        return os.path.basename(urlparse(self.weights.url).path) if self.weights is not None else self.file

    @property
    def published_mib(self) -> float | None:
        """torchvision's `_file_size` metadata, in MiB."""
        return self.weights.meta.get("_file_size") if self.weights is not None else None

    @property
    def num_classes(self) -> int:
        return len(self.weights.meta["categories"])

    def path(self, override: Path | None = None) -> Path:
        """Where the file is looked up now."""
        if override is not None:
            return Path(override)
        if self.name == "hopenet" and os.environ.get(HOPENET_ENV):
            return Path(os.environ[HOPENET_ENV])
        return checkpoints_dir() / self.file_name

    def missing_line(self, override: Path | None = None) -> str | None:
        """None when the file is present, else one line naming it and where to put it."""
        path = self.path(override)
        if path.is_file():
            return None
        return (
            f"{path.name} ({self.name}) is missing: copy it to {path}, "
            f"or run `handover models fetch {self.name}` on a machine with network"
        )

    def missing_lines(self, override: Path | None = None) -> list[str]:
        """`missing_line` as a module's `missing_weights()` answers: [] when the file is present."""
        line = self.missing_line(override)
        return [line] if line else []

    def build(self, **kwargs) -> nn.Module:
        return self.builder(self.num_classes, **kwargs)


SPECS: dict[str, WeightSpec] = {
    spec.name: spec
    for spec in (
        WeightSpec(
            "fasterrcnn_resnet50_fpn_v2",
            "object",
            "object detector (default)",
            FasterRCNN_ResNet50_FPN_V2_Weights.COCO_V1,
            _resnet50_fpn_v2,
            profiles=("accurate",),
        ),
        WeightSpec(
            "fasterrcnn_mobilenet_v3_large_fpn",
            "object",
            "object detector (--detector mobilenet)",
            FasterRCNN_MobileNet_V3_Large_FPN_Weights.COCO_V1,
            _mobilenet_v3_fpn,
            profiles=("fast",),
        ),
        WeightSpec(
            "keypointrcnn_resnet50_fpn",
            "keypoints",
            "body keypoints",
            KeypointRCNN_ResNet50_FPN_Weights.COCO_V1,
            _keypoint_rcnn,
            profiles=("accurate", "fast"),
        ),
        WeightSpec(
            "hopenet",
            "headpose",
            "head pose (ResNet-50 Hopenet, robust alpha=1)",
            source=HOPENET_URL,
            file=HOPENET_FILE,
            profiles=("accurate", "fast"),
        ),
        # --profile yolo: ultralytics YOLO11n (COCO's 80 classes) and YOLO11n-pose (people, 17 COCO keypoints);
        # built from the yaml the ultralytics package ships (perception/yolo.py), AGPL-3.0.
        WeightSpec(
            "yolo11n",
            "object",
            "object detector (--profile yolo; ultralytics, AGPL-3.0)",
            source=YOLO_RELEASE + "yolo11n.pt",
            file="yolo11n.pt",
            profiles=("yolo",),
        ),
        WeightSpec(
            "yolo11n-pose",
            "keypoints",
            "body keypoints (--profile yolo; ultralytics, AGPL-3.0)",
            source=YOLO_RELEASE + "yolo11n-pose.pt",
            file="yolo11n-pose.pt",
            profiles=("yolo",),
        ),
        # ImageNet backbones of the image baselines (`eval --method e2e-*`, `skeleton-resnet50`); not perception.
        WeightSpec("alexnet", "baseline", "e2e-alexnet backbone (ImageNet)", AlexNet_Weights.IMAGENET1K_V1),
        WeightSpec("resnet50", "baseline", "e2e-resnet50 / skeleton-resnet50 backbone", ResNet50_Weights.IMAGENET1K_V1),
    )
}
HOPENET = SPECS["hopenet"]
YOLO = ("yolo11n", "yolo11n-pose")


def spec(name: str) -> WeightSpec:
    if name not in SPECS:
        raise InputError(f"unknown model {name!r}; known models: {', '.join(SPECS)}")
    return SPECS[name]


def read_checkpoint(path: Path, what: str):
    """`torch.load(weights_only=True)`: a checkpoint is data, never code. Unreadable -> one clear line."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch.load raises many types (UnpicklingError, RuntimeError, EOFError, ...)
        raise InputError(f"{path}: cannot be read as a {what} checkpoint ({first_line(err)})") from err


def _keep_bare(self, *args, **kwargs) -> None:
    """A pickle makes objects with `__new__` and gives them their state; only a hostile file calls the class."""


@functools.cache
def _bare(kind: type) -> type:
    """`kind` whose constructor does nothing, under its own pickled name."""
    return type(kind.__name__, (kind,), {"__init__": _keep_bare, "__module__": kind.__module__})


def read_network_pickle(path: Path, name: str, classes: Mapping[str, type]):
    """A file that pickles a whole network (ultralytics' release files), read as data. Every global it names must
    be one of `classes` (the network's own classes, by pickled name), checked before anything is unpickled; each
    is then only made bare and given its state, never called with the file's arguments (ultralytics'
    `DetectionModel(config)` evaluates strings from its config). Everything else is `weights_only=True` data."""
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception as err:  # a truncated or foreign file fails in many ways
        raise InputError(f"{path}: cannot be read as {name} weights ({first_line(err)})") from err
    refused = sorted(key for key in names if key not in classes)  # the file's own order is a set's: not stable
    if refused:
        raise InputError(
            f"{path}: not loaded: it names {refused[0]}, which is not a class of the {name} network (a weights "
            f"file holds only those); fetch it again with `handover models fetch {name}`"
        )
    try:
        with torch.serialization.safe_globals([(_bare(classes[key]), key) for key in names]):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise InputError(f"{path}: cannot be read as {name} weights ({first_line(err)})") from err


def load_torchvision_state(spec: WeightSpec) -> dict:
    """The cached COCO weights, through torchvision's own weights API; never downloads (the file must be there)."""
    line = spec.missing_line()
    if line is not None:
        raise MissingWeightsError([line])
    try:
        # A cached file is not re-hashed by torch.hub, so the file is read as it is.
        return spec.weights.get_state_dict(progress=False, check_hash=True, weights_only=True, map_location="cpu")
    except Exception as err:
        raise InputError(
            f"{spec.path()}: cannot be read as {spec.name} weights ({first_line(err)}); "
            f"delete it and run `handover models fetch {spec.name}`"
        ) from err


def load_strict(model: nn.Module, state: dict, path: Path, what: str, allowed_missing: frozenset[str] = frozenset()):
    """load_state_dict with an error line that names the file and the mismatching keys."""
    if not isinstance(state, dict) or not all(isinstance(value, torch.Tensor) for value in state.values()):
        raise InputError(f"{path}: not a {what} checkpoint (expected a state dict of tensors)")
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as err:
        shapes = [line.strip() for line in str(err).splitlines() if "size mismatch" in line]
        raise InputError(f"{path}: not a {what} checkpoint ({shapes[0] if shapes else 'shape mismatch'})") from err
    missing = [key for key in missing if key not in allowed_missing]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys, e.g. {missing[0]}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys, e.g. {unexpected[0]}")
        raise InputError(f"{path}: not a {what} checkpoint ({'; '.join(parts)})")


@dataclass(frozen=True)
class WeightStatus:
    name: str
    role: str
    summary: str
    file: str
    path: str
    present: bool
    size_mib: float | None  # of the file when present, else the published size


def status(hopenet_path: Path | None = None) -> list[WeightStatus]:
    rows = []
    for item in SPECS.values():
        path = item.path(hopenet_path if item is HOPENET else None)
        present = path.is_file()
        size = round(path.stat().st_size / 2**20, 3) if present else item.published_mib
        rows.append(WeightStatus(item.name, item.role, item.summary, path.name, str(path), present, size))
    return rows


def fetch(
    name: str,
    url: str | None = None,
    hopenet_path: Path | None = None,
    *,
    check: Callable[[Path], None] = lambda download: None,
    progress: bool = True,
) -> Path:
    """Download one model's weights to its lookup path. torchvision files go through torchvision's weights API,
    which checks the hash in the file name; Hopenet (from `url`, default: the official release) and YOLO are
    downloaded beside the target and `check`ed there, so a failed or bad download leaves the file in place as
    it was."""
    item = spec(name)
    if url is not None and item is not HOPENET:
        raise InputError(f"--url is for hopenet only; {name} is fetched from torchvision's own URL")
    path = item.path(hopenet_path if item is HOPENET else None)
    source = url or item.url
    if item.weights is not None:
        _download(item, source, path, lambda: item.weights.get_state_dict(
            progress=progress, check_hash=True, weights_only=True, map_location="cpu"
        ))  # fmt: skip
        return path
    with atomic_path(path) as download:
        _download(item, source, path, lambda: torch.hub.download_url_to_file(source, str(download), progress=progress))
        check(download)
    return path


def _download(item: WeightSpec, source: str, path: Path, get: Callable[[], object]) -> None:
    # torch.hub opens its URLs without a timeout, so a server that accepts and never answers would hang the fetch
    # for ever: each wait for the server is bounded by the socket default, for the download only.
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(DOWNLOAD_WAIT_S)
    try:
        # torch.hub announces downloads on stdout; stdout is kept for machine-readable output.
        with contextlib.redirect_stdout(sys.stderr):
            get()
    except Exception as err:  # the network fails in many ways (URLError, timeouts, SSL, hash mismatch)
        raise HandoverError(
            f"cannot download {item.name} from {source} ({first_line(err)}); check the network, "
            f"or copy {path.name} to {path} by hand"
        ) from err
    finally:
        socket.setdefaulttimeout(previous)
