"""How the models are prepared for inference: `prepare`, which every module's `attach` calls once.

Two kinds of change, told apart because only one of them can be switched off:

- **Precision fixes, always on** (`HANDOVER_NO_ACCEL=1` leaves them): in bf16/fp16 the small output heads run in
  float32 (`keep_float32`) and every RPN's anchors are made in float32 (`keep_anchors_float32`); without them a
  box coordinate near 500 px is rounded to a multiple of 2-8 px. In fp32 they change nothing. Giving torchvision
  the user's score threshold (`base.score_floor`, in the modules' `load`) is public API and keeps exactly the
  detections that filtering afterwards would, so it is not switched either.
- **Speed-ups**, which leave the results equal up to float rounding: batch norms folded into their convolutions,
  the vectorised RoIAlign, channels-last in reduced precision, oneDNN's fused bf16 convolutions on the CPU.
  `HANDOVER_NO_ACCEL=1` switches every one off, and the models run as torchvision wrote them. Each relies on
  private API or internal layout of the torch / torchvision it was written against (`WRITTEN_FOR`, matched on
  major.minor: patch releases keep the private ops): on another version, or where the private op is absent,
  that speed-up is off, with a one-line notice once per process on this module's logger. One is written for one
  kind of CPU: the fused bf16 convolutions need native bf16 (AMX-BF16 or AVX512-BF16; oneDNN has no bf16
  convolution on AVX2-only CPUs), checked at run time (`devices.cpu_capability()`) when a model is prepared;
  elsewhere they are off with the same notice, and bf16 runs as plain autocast.
"""

from __future__ import annotations

import functools
import logging
import os
import re
from collections.abc import Sequence

import torch
import torch.nn.functional as F
import torchvision
from torch import nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.resnet import Bottleneck
from torchvision.ops import FrozenBatchNorm2d, MultiScaleRoIAlign

from handover_cli import devices
from handover_cli.perception.base import check_precision

LOG = logging.getLogger(__name__)
WRITTEN_FOR = {"torch": "2.14.1", "torchvision": "0.29.1"}
FOLD, ROI_ALIGN, CHANNELS_LAST, FUSED = (
    "batch-norm folding",
    "vectorised RoIAlign",
    "channels-last",
    "fused oneDNN convolutions",
)
# Whose private API or module layout each speed-up relies on (channels-last is public API).
RELIES_ON = {FOLD: ("torchvision",), ROI_ALIGN: ("torchvision",), CHANNELS_LAST: (), FUSED: ("torch", "torchvision")}
# The MultiScaleRoIAlign attributes the vectorised forward reads (torchvision sets scales/map_levels lazily).
POOLER_ATTRIBUTES = ("featmap_names", "sampling_ratio", "output_size", "scales", "map_levels")
_noticed: set[str] = set()


def switched_off() -> bool:
    """`HANDOVER_NO_ACCEL` set to anything but empty or 0 switches every speed-up off."""
    return os.environ.get("HANDOVER_NO_ACCEL", "") not in ("", "0")


def _off(speedup: str, reason: str) -> bool:
    if speedup not in _noticed:
        _noticed.add(speedup)
        LOG.warning("perception speed-up off: %s (%s); results are the same, only slower", speedup, reason)
    return False


def _major_minor(version: str) -> tuple[str, ...]:
    match = re.match(r"(\d+)\.(\d+)", version)
    return match.groups() if match else (version,)


def allowed(speedup: str) -> bool:
    """Whether `speedup` runs here: not switched off, and this torch / torchvision is the one it was written for."""
    if switched_off():
        return False
    installed = {"torch": torch.__version__, "torchvision": torchvision.__version__}
    for library in RELIES_ON[speedup]:
        if _major_minor(installed[library]) != _major_minor(WRITTEN_FOR[library]):
            return _off(speedup, f"written for {library} {WRITTEN_FOR[library]}, this is {installed[library]}")
    return True


def channels_last(precision: str) -> bool:
    """Whether models and their inputs go channels-last (faster convolutions in reduced precision)."""
    return precision != "fp32" and allowed(CHANNELS_LAST)


def prepare(model: nn.Module, device: torch.device, precision: str, float32_heads: Sequence[nn.Module]) -> nn.Module:
    """Eval mode on `device` with the precision fixes, then every speed-up this install allows. The model is for
    inference only afterwards (folded norms: its state dict no longer has their keys)."""
    check_precision(precision)
    model.eval().requires_grad_(False).to(device)
    keep_anchors_float32(model)
    if precision != "fp32":
        for head in float32_heads:
            keep_float32(head, device.type)
    if allowed(FOLD):
        fold_batch_norms(model)
    if allowed(ROI_ALIGN):
        use_fast_roi_align(model)
    if channels_last(precision):
        model.to(memory_format=torch.channels_last)
    if precision == "bf16" and device.type == "cpu" and allowed(FUSED):
        cpu = devices.cpu_capability()
        if not cpu.native_bf16:
            _off(FUSED, f"written for CPUs with native bf16, AMX-BF16 or AVX512-BF16; this is an {cpu.describe()}")
        elif fused_convolutions_available():
            fuse_convolutions(model)
        else:
            _off(FUSED, f"torch {torch.__version__} has no working torch.ops.mkldnn._convolution_pointwise")
    return model


# --- precision fixes (always on) ------------------------------------------------------------------


def keep_float32(module: nn.Module, device_type: str) -> None:
    """Run `module` in float32 even inside autocast.

    Used for the small output layers (box deltas, class logits, keypoint heatmaps, angle bins): in bf16 a box
    coordinate near 500 px is rounded to a multiple of 2-4 px and bin logits lose the precision the expected
    angle needs, while these layers cost almost nothing in float32. The state dict keys stay unchanged.
    """
    forward = module.forward

    def float32_forward(*args):
        with torch.autocast(device_type, enabled=False):
            return forward(*(arg.float() if isinstance(arg, torch.Tensor) else arg for arg in args))

    module.forward = float32_forward


def keep_anchors_float32(model: nn.Module) -> int:
    """Make every AnchorGenerator's anchors in float32, whatever the feature maps' dtype; returns how many.

    torchvision's AnchorGenerator casts its anchors (and, for good, its cell anchors) to the feature maps'
    dtype: under bf16 autocast an anchor at x = 1300 px is rounded to a multiple of 8 px, and a 32 px anchor's
    width by up to 27 %, before the float32 box decoder sees it. It reads only the maps' shape, dtype and device,
    so it is handed float32 stand-ins of the same shape that allocate nothing.
    """
    generators = [module for module in model.modules() if isinstance(module, AnchorGenerator)]
    for generator in generators:
        forward = generator.forward

        def float32_forward(image_list, feature_maps, forward=forward):
            shapes = [torch.zeros((), device=f.device).expand(f.shape) for f in feature_maps]
            return forward(image_list, shapes)

        generator.forward = float32_forward
    return len(generators)


# --- speed-up: batch norms folded into convolutions ---------------------------------------------


def _foldable(conv: nn.Module, norm: nn.Module) -> bool:
    if isinstance(norm, FrozenBatchNorm2d):
        frozen = True
    elif isinstance(norm, nn.BatchNorm2d):
        frozen = not norm.training and norm.running_var is not None
    else:
        return False
    return frozen and isinstance(conv, nn.Conv2d) and conv.out_channels == norm.running_var.shape[0]


def _fold(conv: nn.Conv2d, norm: nn.Module) -> None:
    """conv then norm == one conv with scaled weights and a shifted bias (exact up to float rounding)."""
    with torch.no_grad():
        weight = norm.weight if norm.weight is not None else torch.ones_like(norm.running_var)
        bias = norm.bias if norm.bias is not None else torch.zeros_like(norm.running_mean)
        scale = weight * (norm.running_var + norm.eps).rsqrt()
        shift = bias - norm.running_mean * scale
        if conv.bias is not None:
            shift = shift + conv.bias * scale
        conv.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        conv.bias = nn.Parameter(shift.to(conv.weight.dtype), requires_grad=False)


def fold_batch_norms(model: nn.Module) -> int:
    """Fold every eval-mode (Frozen)BatchNorm2d that directly follows a Conv2d into it; returns how many.

    Pairs are found the way torchvision and ResNet lay them out: `convN` followed by `bnN` in a block
    (Bottleneck, BasicBlock, the ResNet stem), and consecutive children of an `nn.Sequential` (downsample,
    Conv2dNormActivation). A folded norm becomes `nn.Identity`. In reduced precision this spares a separate
    float32 multiply-add over every activation between the convolutions.
    """
    folded = 0
    for module in list(model.modules()):
        if isinstance(module, nn.Sequential):
            children = list(module.named_children())
            for (_, conv), (name, norm) in zip(children, children[1:], strict=False):
                if _foldable(conv, norm):
                    _fold(conv, norm)
                    setattr(module, name, nn.Identity())
                    folded += 1
            continue
        for name, conv in list(module.named_children()):
            if not name.startswith("conv"):
                continue
            norm_name = "bn" + name[len("conv") :]
            norm = getattr(module, norm_name, None)
            if norm is not None and _foldable(conv, norm):
                _fold(conv, norm)
                setattr(module, norm_name, nn.Identity())
                folded += 1
    return folded


# --- speed-up: bf16 convolutions fused with their ReLU and residual add (oneDNN post-ops; CPUs with native bf16) --


@functools.cache
def fused_convolutions_available() -> bool:
    """Whether this torch has oneDNN's fused convolution ops (private API, used by inductor), checked by a call."""
    if not (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")):
        return False
    x = torch.ones(1, 2, 3, 3, dtype=torch.bfloat16).contiguous(memory_format=torch.channels_last)
    weight = -torch.ones(2, 2, 1, 1, dtype=torch.bfloat16).contiguous(memory_format=torch.channels_last)
    bias = torch.ones(2, dtype=torch.bfloat16)
    try:
        with torch.inference_mode():
            out = torch.ops.mkldnn._convolution_pointwise.binary(
                x, x, weight, bias, [0, 0], [1, 1], [1, 1], 1, "add", None, "relu", [], ""
            )
    except (RuntimeError, TypeError):
        return False
    return bool((out == 0).all())  # relu(-2 + 1 + 1)


class FusedConv2d(nn.Module):
    """A Conv2d (its batch norm folded in) and the ReLU after it as one oneDNN bf16 convolution.

    Inside bf16 autocast on the CPU, the convolution runs on bf16 copies of its weights made once (autocast
    would cast them on every call) and applies the ReLU before writing its output, sparing a pass over the
    activation; `residual` is added before the ReLU (a ResNet block's shortcut). Anywhere else it is the
    plain convolution and ReLU.
    """

    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        self.conv = conv
        self.arguments = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
        self.weight = conv.weight.detach().to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
        self.bias = None if conv.bias is None else conv.bias.detach().to(torch.bfloat16)

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        if not (torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16):
            return torch.relu(self.conv(x) if residual is None else self.conv(x) + residual)
        # Channels-last bf16 is what oneDNN fuses (other layouts take a path without bf16 add+ReLU).
        x = x.to(torch.bfloat16, memory_format=torch.channels_last)
        if residual is None:
            return torch.ops.mkldnn._convolution_pointwise(x, self.weight, self.bias, *self.arguments, "relu", [], "")
        return torch.ops.mkldnn._convolution_pointwise.binary(
            x,
            residual.to(torch.bfloat16, memory_format=torch.channels_last),
            self.weight,
            self.bias,
            *self.arguments,
            "add",
            None,
            "relu",
            [],
            "",
        )


def _fusable(conv: nn.Module) -> bool:
    return isinstance(conv, nn.Conv2d) and conv.padding_mode == "zeros" and not isinstance(conv.padding, str)


def _fused_bottleneck_forward(block: nn.Module):
    def forward(x: torch.Tensor) -> torch.Tensor:
        identity = x if block.downsample is None else block.downsample(x)
        out = block.conv2(block.conv1(x))
        return block.conv3(out, residual=identity)

    return forward


def fuse_convolutions(model: nn.Module) -> int:
    """Turn each convolution followed (after folded, now Identity, norms) by a ReLU into a FusedConv2d, and
    the three convolutions, shortcut add and ReLUs of each torchvision ResNet Bottleneck with folded norms;
    returns how many convolutions were fused. For bf16 on the CPU; the arithmetic is autocast's."""
    fused = 0
    for module in list(model.modules()):
        if isinstance(module, Bottleneck) and all(
            isinstance(module.get_submodule(f"bn{i}"), nn.Identity) for i in (1, 2, 3)
        ):
            if not all(_fusable(getattr(module, f"conv{i}")) for i in (1, 2, 3)):
                continue
            module.conv1, module.conv2, module.conv3 = (
                FusedConv2d(module.get_submodule(f"conv{i}")) for i in (1, 2, 3)
            )
            module.forward = _fused_bottleneck_forward(module)
            fused += 3
        elif isinstance(module, (nn.Sequential, nn.ModuleDict)):
            children = list(module.named_children())
            for index, (name, conv) in enumerate(children):
                if not _fusable(conv):
                    continue
                after = index + 1
                while after < len(children) and isinstance(children[after][1], nn.Identity):
                    after += 1
                if after < len(children) and isinstance(children[after][1], nn.ReLU):
                    setattr(module, name, FusedConv2d(conv))
                    setattr(module, children[after][0], nn.Identity())
                    fused += 1
    return fused


# --- speed-up: RoIAlign as one multi-threaded gather ---------------------------------------------


def _axis_samples(start: torch.Tensor, length: torch.Tensor, bins: int, ratio: int, size: torch.Tensor):
    """Per RoI, along one axis: the bins*ratio sample positions' neighbouring indices and bilinear weights,
    with torchvision's border rules (outside [-1, size] -> weight 0; clamped to [0, size - 1])."""
    steps = torch.arange(bins * ratio, dtype=start.dtype, device=start.device)
    bin_size = length / bins
    pos = (
        start[:, None]
        + (steps // ratio)[None] * bin_size[:, None]
        + ((steps % ratio) + 0.5)[None] * (bin_size / ratio)[:, None]
    )
    size = size[:, None]
    inside = ((pos >= -1.0) & (pos <= size)).to(pos.dtype)
    pos = pos.clamp(min=0.0)
    low = pos.floor().to(torch.int64)
    edge = low >= size - 1
    low = torch.minimum(low, size - 1)
    high = torch.where(edge, low, low + 1)
    frac = torch.where(edge, 0.0, pos - low)
    return torch.stack([low, high], -1), torch.stack([(1.0 - frac) * inside, frac * inside], -1)


def roi_align(
    levels: Sequence[torch.Tensor],
    rois: torch.Tensor,
    level_of_roi: torch.Tensor,
    output_size: tuple[int, int],
    spatial_scales: Sequence[float],
    sampling_ratio: int,
) -> torch.Tensor:
    """torchvision's `roi_align` (aligned=False, a fixed sampling ratio) of each RoI on its feature level, as
    one weighted gather.

    torchvision's CPU kernel runs on one thread, over NCHW float32 (so under autocast every feature map is
    first cast and transposed), one level at a time; here all levels' pixels become the rows of one float32
    table (channels last) and each output bin is the weighted sum of its sampled rows (`embedding_bag`),
    returned in the features' dtype, in the order of `rois` (N x 5: image index, x1, y1, x2, y2).
    """
    n, channels = levels[0].shape[:2]
    count, (bins_y, bins_x), ratio = rois.shape[0], output_size, sampling_ratio
    if count == 0:
        return levels[0].new_zeros((0, channels, bins_y, bins_x))
    device = levels[0].device
    with torch.autocast(device.type, enabled=False):
        # Only the levels some RoI is pooled from are copied into the table.
        used = set(level_of_roi.unique().tolist())
        pixels = [n * level.shape[2] * level.shape[3] if i in used else 0 for i, level in enumerate(levels)]
        starts = [sum(pixels[:i]) for i in range(len(levels))]
        table = torch.empty((sum(pixels), channels), dtype=torch.float32, device=device)
        for level, first, rows in zip(levels, starts, pixels, strict=True):
            if rows:
                table[first : first + rows].copy_(level.permute(0, 2, 3, 1).reshape(rows, channels))
        per_level = torch.tensor(
            [
                [first, level.shape[2], level.shape[3], scale]
                for first, level, scale in zip(starts, levels, spatial_scales, strict=True)
            ],
            dtype=torch.float64,
            device=device,
        )[level_of_roi]
        start, height, width = (per_level[:, i].to(torch.int64) for i in range(3))
        rois = rois.float()
        x1, y1, x2, y2 = (rois[:, 1:] * per_level[:, 3:].float()).unbind(1)
        xi, xw = _axis_samples(x1, (x2 - x1).clamp(min=1.0), bins_x, ratio, width)
        yi, yw = _axis_samples(y1, (y2 - y1).clamp(min=1.0), bins_y, ratio, height)
        # Index layout (roi, bin y, bin x, sample y, corner y, sample x, corner x): one bag per output bin.
        grid = (count, bins_y, 1, ratio, 2, 1, 1), (count, 1, bins_x, 1, 1, ratio, 2)
        image = rois[:, 0].to(torch.int64)
        base = (start + image * height * width).reshape(count, 1, 1, 1, 1, 1, 1)
        index = base + yi.reshape(grid[0]) * width.reshape(count, 1, 1, 1, 1, 1, 1) + xi.reshape(grid[1])
        weight = yw.reshape(grid[0]) * xw.reshape(grid[1]) / (ratio * ratio)
        pooled = F.embedding_bag(
            index.reshape(count * bins_y * bins_x, -1),
            table,
            per_sample_weights=weight.reshape(count * bins_y * bins_x, -1),
            mode="sum",
        )
    return pooled.reshape(count, bins_y, bins_x, channels).permute(0, 3, 1, 2).to(levels[0].dtype)


def _multiscale_forward(pooler: MultiScaleRoIAlign):
    """MultiScaleRoIAlign.forward with `roi_align` above: the same level mapping, the same output."""
    original = pooler.forward

    def forward(x, boxes, image_shapes):
        if pooler.sampling_ratio <= 0:  # adaptive sampling: torchvision's own kernel
            return original(x, boxes, image_shapes)
        levels = [value for name, value in x.items() if name in pooler.featmap_names]  # as torchvision filters
        if pooler.scales is None or pooler.map_levels is None:
            # torchvision's forward sets up the scales and the level mapper (from the shapes: empty batch, no RoIs).
            original({name: value[:0] for name, value in x.items()}, [box[:0] for box in boxes], image_shapes)
        rois = torch.cat([torch.cat([torch.full_like(b[:, :1], i), b], dim=1) for i, b in enumerate(boxes)])
        if len(levels) == 1:
            level_of_roi = torch.zeros(rois.shape[0], dtype=torch.int64, device=rois.device)
        else:
            level_of_roi = pooler.map_levels(boxes)
        return roi_align(levels, rois, level_of_roi, tuple(pooler.output_size), pooler.scales, pooler.sampling_ratio)

    return forward


def use_fast_roi_align(model: nn.Module) -> int:
    """Route every MultiScaleRoIAlign of `model` through `roi_align` above; returns how many. A pooler without
    the attributes the vectorised forward reads is left to torchvision."""
    poolers = [module for module in model.modules() if isinstance(module, MultiScaleRoIAlign)]
    missing = [name for pooler in poolers for name in POOLER_ATTRIBUTES if not hasattr(pooler, name)]
    if missing:
        _off(ROI_ALIGN, f"torchvision's MultiScaleRoIAlign has no {missing[0]}")
        return 0
    for pooler in poolers:
        pooler.forward = _multiscale_forward(pooler)
    return len(poolers)
