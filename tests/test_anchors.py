"""The RPN anchors do not depend on the precision the backbone runs in (torchvision makes them in its dtype)."""

from __future__ import annotations

import pytest
import torch
from torchvision.models.detection.image_list import ImageList

from handover_cli.perception import weights
from handover_cli.perception.base import inference
from handover_cli.perception.keypoints import KeypointDetector
from handover_cli.perception.objects import ObjectDetector

CPU = torch.device("cpu")
# (precision, padded batch height, width): the default 800 x 1333 (padded to 1344) in bf16; in fp16 a batch wider
# than 2048 px, where fp16 integers are 2 px apart (the largest --max-size, 8192, is 4 px).
CASES = (("bf16", 800, 1344), ("fp16", 64, 4160))
DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def _detector(name: str):
    """The production module around a randomly initialised model of the architecture."""
    if name == "keypointrcnn_resnet50_fpn":
        return KeypointDetector()
    return ObjectDetector("mobilenet" if "mobilenet" in name else "resnet50")


def _anchors(model, height: int, width: int, dtype: torch.dtype) -> torch.Tensor:
    """Anchors for feature maps of `dtype` laid out as the backbone would for a height x width batch."""
    levels = model.backbone(torch.zeros(1, 3, 64, 64)).values()
    maps = [torch.zeros(1, 1, height * f.shape[-2] // 64, width * f.shape[-1] // 64, dtype=dtype) for f in levels]
    image = torch.zeros(1, 3, height, width)
    return model.rpn.anchor_generator(ImageList(image, [(height, width)]), maps)[0]


@pytest.mark.parametrize(
    "name", ["fasterrcnn_resnet50_fpn_v2", "fasterrcnn_mobilenet_v3_large_fpn", "keypointrcnn_resnet50_fpn"]
)
def test_anchors_under_reduced_precision_equal_float32_anchors(name):
    model = weights.SPECS[name].build().eval()
    with torch.inference_mode():
        expected = [_anchors(model, height, width, torch.float32) for _, height, width in CASES]
        module = _detector(name)
        module.attach(model, CPU, "bf16")
        for (precision, height, width), want in zip(CASES, expected, strict=True):
            with inference(CPU, precision):
                got = _anchors(module.model, height, width, DTYPES[precision])
            assert got.dtype == torch.float32
            assert torch.equal(got, want), precision
    assert all(cell.dtype == torch.float32 for cell in module.model.rpn.anchor_generator.cell_anchors)
