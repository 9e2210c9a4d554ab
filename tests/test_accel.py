"""perception/accel.py: the speed-ups change no detection (HANDOVER_NO_ACCEL=1 gives the same ones, paired as
sets), switching them off leaves the precision fixes on, and a speed-up written for another torch / torchvision, or
for a CPU with native bf16 on one without, is off with one notice (both branches, by forcing the capability)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
import torchvision
from helpers import FP32_BOX_PX, FP32_DEGREES, FP32_LOGIT, detections_of, pair_detections
from PIL import Image
from torch import nn
from torchvision.models.detection.image_list import ImageList
from torchvision.ops import FrozenBatchNorm2d, MultiScaleRoIAlign

from handover_cli import devices
from handover_cli.devices import CpuCapability
from handover_cli.perception import HeadPoseEstimator, KeypointDetector, ObjectDetector, accel
from handover_cli.perception.base import inference

CPU = torch.device("cpu")
NORMS = (nn.BatchNorm2d, FrozenBatchNorm2d)
OBJECT_SCORE, PERSON_SCORE = 0.9, 0.5


def _modules() -> dict:
    """The three modules as extraction builds them, at a small size. On the astronaut the stand-ins keep about 60
    objects at 0.9 and 6 people at 0.5, under torchvision's top-100 cut (a cut through near-tied scores would
    keep other boxes on another path or CPU)."""
    return {
        "object": ObjectDetector(classes=["any"], score=OBJECT_SCORE, min_size=128, max_size=128),
        "keypoints": KeypointDetector(score=PERSON_SCORE, min_size=128, max_size=128),
        "headpose": HeadPoseEstimator(face_prob=0.9),
    }


@pytest.fixture(scope="module")
def both_paths(standin_weights, astronaut_path):
    """Per path ("accel", "plain" = HANDOVER_NO_ACCEL=1): the loaded modules and their results on the astronaut
    (128 px for the detectors, the face region for head pose)."""
    image = np.asarray(Image.open(astronaut_path).convert("RGB"))
    inputs = {
        "object": [np.ascontiguousarray(image[::4, ::4])],
        "headpose": [np.ascontiguousarray(image[:256, 96:352])],
    }
    inputs["keypoints"] = inputs["object"]
    paths = {}
    for path, flag in (("accel", "0"), ("plain", "1")):
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("TORCH_HOME", str(standin_weights.torch_home))
            patch.setenv("HANDOVER_HOPENET_WEIGHTS", str(standin_weights.hopenet))
            patch.setenv("HANDOVER_NO_ACCEL", flag)
            modules = _modules()
            for module in modules.values():
                module.load(CPU, "fp32")
        paths[path] = modules, {role: module(inputs[role]) for role, module in modules.items()}
    return paths


def test_objects_are_the_same_without_the_speedups(both_paths):
    (fast,), (plain,) = both_paths["accel"][1]["object"], both_paths["plain"][1]["object"]
    assert len(plain.pred_boxes) < both_paths["plain"][0]["object"].model.roi_heads.detections_per_img
    assert len(pair_detections(detections_of(fast), detections_of(plain), threshold=OBJECT_SCORE)) > 5


def test_people_and_keypoints_are_the_same_without_the_speedups(both_paths):
    (fast,), (plain,) = both_paths["accel"][1]["keypoints"], both_paths["plain"][1]["keypoints"]
    pairs = pair_detections(detections_of(fast), detections_of(plain), threshold=PERSON_SCORE)
    assert len(pairs) > 2
    for i, j in pairs.items():
        fast_points, plain_points = np.array(fast.pred_keypoints[i]), np.array(plain.pred_keypoints[j])
        assert np.allclose(fast_points[..., :2], plain_points[..., :2], rtol=0, atol=FP32_BOX_PX)
        assert np.allclose(fast_points[..., 2], plain_points[..., 2], rtol=0, atol=FP32_LOGIT)


def test_head_poses_are_the_same_without_the_speedups(both_paths):
    ((fast,),), ((plain,),) = both_paths["accel"][1]["headpose"], both_paths["plain"][1]["headpose"]
    assert (fast.box, fast.score) == (plain.box, plain.score)  # MTCNN is not prepared
    assert [fast.yaw, fast.pitch, fast.roll] == pytest.approx([plain.yaw, plain.pitch, plain.roll], abs=FP32_DEGREES)


def test_no_accel_leaves_the_models_as_torchvision_wrote_them(both_paths):
    for path, folded in (("accel", True), ("plain", False)):
        modules = both_paths[path][0]
        for role in ("object", "keypoints", "headpose"):
            norms = [m for m in modules[role].model.modules() if isinstance(m, NORMS)]
            assert (not norms) is folded, (path, role)
        poolers = [m for m in modules["object"].model.modules() if isinstance(m, MultiScaleRoIAlign)]
        assert poolers and all(("forward" in vars(pooler)) is folded for pooler in poolers), path


def test_no_accel_keeps_the_precision_fixes(standin_torch_home, monkeypatch):
    """bf16 without the speed-ups: anchors and output heads still float32, nothing channels-last or fused."""
    monkeypatch.setenv("HANDOVER_NO_ACCEL", "1")
    detector = ObjectDetector("mobilenet", classes=["any"], score=0.0, min_size=96, max_size=96)
    detector.load(CPU, "bf16")
    model = detector.model
    dtypes = []
    model.roi_heads.box_predictor.register_forward_hook(lambda m, args, out: dtypes.extend(t.dtype for t in out))
    image = np.zeros((96, 96, 3), np.uint8)
    assert detector([image])[0].pred_boxes
    assert dtypes == [torch.float32, torch.float32]
    with inference(CPU, "bf16"):
        generator = model.rpn.anchor_generator
        maps = [
            torch.zeros(1, 1, 12 // 2**level, 12 // 2**level, dtype=torch.bfloat16)
            for level in range(len(generator.sizes))
        ]
        anchors = generator(ImageList(torch.zeros(1, 3, 96, 96), [(96, 96)]), maps)[0]
    assert anchors.dtype == torch.float32
    assert not any(isinstance(m, accel.FusedConv2d) for m in model.modules())
    assert [m for m in model.modules() if isinstance(m, NORMS)]
    convolution = next(m for m in model.modules() if isinstance(m, nn.Conv2d) and m.kernel_size == (3, 3))
    assert convolution.weight.is_contiguous()  # not channels-last


def _small_model() -> nn.Module:
    """A convolution with its batch norm and ReLU, and a pooler: what folding, fusing and RoIAlign look for."""
    return nn.Sequential(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4), nn.ReLU(), MultiScaleRoIAlign(["0"], 7, 2))


def test_speedups_written_for_another_torchvision_are_off_with_one_notice_each(monkeypatch, caplog):
    monkeypatch.setattr(accel, "_noticed", set())
    monkeypatch.setattr(torchvision, "__version__", "0.30.0+cpu")
    with caplog.at_level(logging.WARNING, logger=accel.__name__):
        models = [accel.prepare(_small_model(), CPU, "fp32", []) for _ in range(2)]
    assert caplog.messages == [
        f"perception speed-up off: {name} (written for torchvision 0.29.1, this is 0.30.0+cpu); "
        "results are the same, only slower"
        for name in ("batch-norm folding", "vectorised RoIAlign")
    ]
    for model in models:
        assert isinstance(model[1], nn.BatchNorm2d) and "forward" not in vars(model[3])


def test_a_patch_release_keeps_the_speedups(monkeypatch, caplog):
    monkeypatch.setattr(accel, "_noticed", set())
    monkeypatch.setattr(torchvision, "__version__", "0.29.7")
    with caplog.at_level(logging.WARNING, logger=accel.__name__):
        model = accel.prepare(_small_model(), CPU, "fp32", [])
    assert caplog.messages == []
    assert isinstance(model[1], nn.Identity) and "forward" in vars(model[3])


AMX = CpuCapability("x86_64", "AVX512", native_bf16=True)
AVX2 = CpuCapability("x86_64", "AVX2", native_bf16=False)


def _bf16_models(monkeypatch, caplog, cpu: CpuCapability, probe, count: int = 1) -> list[nn.Module]:
    """`_small_model()` prepared for bf16 `count` times on a CPU forced to `cpu`, oneDNN's probe answering `probe`."""
    monkeypatch.setattr(accel, "_noticed", set())
    monkeypatch.setattr(devices, "cpu_capability", lambda: cpu)
    monkeypatch.setattr(accel, "fused_convolutions_available", probe)
    with caplog.at_level(logging.WARNING, logger=accel.__name__):
        return [accel.prepare(_small_model(), CPU, "bf16", []) for _ in range(count)]


def test_fused_convolutions_run_on_a_cpu_with_native_bf16(monkeypatch, caplog):
    (model,) = _bf16_models(monkeypatch, caplog, AMX, lambda: True)
    assert caplog.messages == []
    assert isinstance(model[0], accel.FusedConv2d) and isinstance(model[2], nn.Identity)  # the ReLU went into it


def test_fused_convolutions_are_off_with_one_notice_on_a_cpu_without_native_bf16(monkeypatch, caplog):
    """An AVX2-only CPU (most AMD CPUs before Zen 4): oneDNN has no bf16 convolution there, so the private op is
    not even tried; bf16 runs as plain autocast."""
    models = _bf16_models(monkeypatch, caplog, AVX2, lambda: pytest.fail("probed on a CPU without bf16"), count=2)
    assert caplog.messages == [
        "perception speed-up off: fused oneDNN convolutions (written for CPUs with native bf16, AMX-BF16 or "
        "AVX512-BF16; this is an x86_64 CPU, AVX2 kernels, no native bf16); results are the same, only slower"
    ]
    for model in models:
        assert isinstance(model[0], nn.Conv2d) and isinstance(model[1], nn.Identity)  # folded, not fused


def test_fused_convolutions_off_with_a_notice_without_the_private_op(monkeypatch, caplog):
    (model,) = _bf16_models(monkeypatch, caplog, AMX, lambda: False)
    assert caplog.messages == [
        f"perception speed-up off: fused oneDNN convolutions (torch {torch.__version__} has no working "
        "torch.ops.mkldnn._convolution_pointwise); results are the same, only slower"
    ]
    assert isinstance(model[0], nn.Conv2d) and isinstance(model[1], nn.Identity)  # folded, not fused


@pytest.mark.parametrize(("value", "off"), [(None, False), ("", False), ("0", False), ("1", True), ("yes", True)])
def test_handover_no_accel_values(monkeypatch, value, off):
    if value is None:
        monkeypatch.delenv("HANDOVER_NO_ACCEL", raising=False)
    else:
        monkeypatch.setenv("HANDOVER_NO_ACCEL", value)
    assert accel.switched_off() is off
    assert accel.channels_last("bf16") is not off and accel.channels_last("fp32") is False
