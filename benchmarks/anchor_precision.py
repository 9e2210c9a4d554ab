"""How far the RPN anchors of each detector move under bf16/fp16 autocast, against float32, in pixels.

    PYTHONPATH=. .venv/bin/python benchmarks/anchor_precision.py [--height 800] [--width 1344]

Builds each architecture with random weights (no download), prepares it as extraction does, and runs its
anchor generator on feature maps of the autocast dtype for one padded input of the given size.
"""

from __future__ import annotations

import argparse

import torch
from torchvision.models.detection.image_list import ImageList

from handover_cli.perception import weights
from handover_cli.perception.accel import prepare

DETECTORS = ("fasterrcnn_resnet50_fpn_v2", "fasterrcnn_mobilenet_v3_large_fpn", "keypointrcnn_resnet50_fpn")
DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def anchors(model, height: int, width: int, dtype: torch.dtype) -> torch.Tensor:
    """The anchors for one padded height x width input, from feature maps of `dtype` (what autocast gives), shaped
    by the backbone's strides (measured on a small input, so large sizes cost no backbone pass)."""
    with torch.inference_mode():
        levels = model.backbone(torch.zeros(1, 3, 256, 256)).values()
        maps = [
            torch.zeros(1, f.shape[1], -(-height * f.shape[-2] // 256), -(-width * f.shape[-1] // 256), dtype=dtype)
            for f in levels
        ]
        image = torch.zeros(1, 3, height, width)
        return model.rpn.anchor_generator(ImageList(image, [(height, width)]), maps)[0].float()


def report(height: int, width: int, precision: str, fixed: bool) -> None:
    for name in DETECTORS:
        model = weights.SPECS[name].build().eval()
        if fixed:
            prepare(model, torch.device("cpu"), precision, [])
        reference = anchors(model, height, width, torch.float32)
        reduced = anchors(model, height, width, DTYPES[precision])
        error = (reduced - reference).abs().max().item()
        widths = reference[:, 2] - reference[:, 0]
        small = widths <= 32
        relative = 100 * (((reduced[:, 2] - reduced[:, 0]) - widths).abs()[small] / widths[small]).max().item()
        print(
            f"{name} {height}x{width} {precision} {'fixed' if fixed else 'torchvision'}: "
            f"max |anchor - fp32| = {error:g} px, max width error of <=32 px anchors = {relative:.1f} %"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=800, help="The padded input's height in pixels.")
    parser.add_argument("--width", type=int, default=1344, help="The padded input's width in pixels.")
    args = parser.parse_args()
    for precision in DTYPES:
        for fixed in (False, True):
            report(args.height, args.width, precision, fixed)


if __name__ == "__main__":
    main()
