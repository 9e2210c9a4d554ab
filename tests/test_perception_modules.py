"""The three modules: exact model inputs, fakes with known detections, real MTCNN, reduced precision."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
import torch
from helpers import detections_of, pair_detections
from PIL import Image
from torch import nn
from torchvision.models.resnet import Bottleneck
from torchvision.ops import FrozenBatchNorm2d, MultiScaleRoIAlign
from torchvision.ops import roi_align as torchvision_roi_align
from torchvision.ops.misc import Conv2dNormActivation

from handover_cli.devices import cpu_capability
from handover_cli.perception import HeadPoseEstimator, KeypointDetector, ObjectDetector, weights
from handover_cli.perception.accel import (
    FusedConv2d,
    fold_batch_norms,
    fuse_convolutions,
    fused_convolutions_available,
    roi_align,
    use_fast_roi_align,
)
from handover_cli.perception.base import score_floor
from handover_cli.perception.headpose import bins_to_degrees, crop_box
from handover_cli.schemas import HeadPose, KeypointDetection, ObjectDetection
from handover_cli.vocab import COCO_CATEGORIES

CPU = torch.device("cpu")
RED_NORMALISED = [(1 - 0.485) / 0.229, (0 - 0.456) / 0.224, (0 - 0.406) / 0.225]
BLUE_NORMALISED = [(0 - 0.485) / 0.229, (0 - 0.456) / 0.224, (1 - 0.406) / 0.225]


def red_blue(height: int, width: int) -> np.ndarray:
    """Left half pure red, right half pure blue, RGB uint8."""
    image = np.zeros((height, width, 3), np.uint8)
    image[:, : width // 2, 0] = 255
    image[:, width // 2 :, 2] = 255
    return image


class Captured(Exception):
    """Raised by a hook once the model input is recorded, so the rest of the forward pass is skipped."""


def capture(seen: dict, key: str, value) -> None:
    seen[key] = value
    raise Captured


@pytest.fixture(scope="module")
def loaded(standin_weights):
    """The production loading path on the stand-ins, once for this module (min_size 240 keeps it quick)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("TORCH_HOME", str(standin_weights.torch_home))
        patch.setenv("HANDOVER_HOPENET_WEIGHTS", str(standin_weights.hopenet))
        modules = {
            "object": ObjectDetector(min_size=240),
            "keypoints": KeypointDetector(min_size=240),
            "headpose": HeadPoseEstimator(),
        }
        for module in modules.values():
            module.load(CPU, "fp32")
    return modules


# --- the exact tensors the models receive ------------------------------------------------------------------


@pytest.mark.parametrize("role", ["object", "keypoints"])
def test_detectors_receive_rgb_in_0_1_at_the_configured_size(loaded, role):
    model = loaded[role].model
    seen = {}
    hooks = [
        model.register_forward_pre_hook(lambda m, args: seen.update(images=[t.clone() for t in args[0]])),
        model.transform.register_forward_hook(lambda m, args, out: capture(seen, "batch", out[0])),
    ]
    try:
        with pytest.raises(Captured):
            loaded[role]([red_blue(120, 160)])
    finally:
        for hook in hooks:
            hook.remove()
    (image,) = seen["images"]
    assert image.dtype == torch.float32 and image.shape == (3, 120, 160)
    assert torch.equal(image[:, :, :80], torch.tensor([1.0, 0.0, 0.0])[:, None, None].expand(3, 120, 80))
    assert torch.equal(image[:, :, 80:], torch.tensor([0.0, 0.0, 1.0])[:, None, None].expand(3, 120, 80))
    # torchvision's transform: shorter side to min_size (120 -> 240), then ImageNet mean/std.
    assert seen["batch"].image_sizes == [(240, 320)]
    batch = seen["batch"].tensors[0]
    assert batch[:, 100, 10].tolist() == pytest.approx(RED_NORMALISED, abs=1e-5)
    assert batch[:, 100, 300].tolist() == pytest.approx(BLUE_NORMALISED, abs=1e-5)


def test_default_sizes_are_torchvisions(loaded):
    assert (ObjectDetector().sizes, KeypointDetector().sizes) == ({}, {})
    for name in ("fasterrcnn_mobilenet_v3_large_fpn", "keypointrcnn_resnet50_fpn"):
        transform = weights.SPECS[name].build().transform
        assert (transform.min_size[-1], transform.max_size) == (800, 1333)  # eval uses the last min_size
    assert loaded["object"].model.transform.min_size == (240,)


class FakeMTCNN:
    """Answers `detect` from a function of each image; records what it was given."""

    def __init__(self, faces_of):
        self.faces_of = faces_of
        self.batches = []

    def detect(self, batch):
        self.batches.append(batch.copy())
        faces = [self.faces_of(image) for image in batch]
        boxes = [np.array([box for box, _ in f], dtype=np.float32) if f else None for f in faces]
        probs = [np.array([prob for _, prob in f], dtype=np.float32) if f else [None] for f in faces]
        return boxes, probs


def test_mtcnn_and_hopenet_receive_rgb_and_imagenet_normalised_crops(loaded):
    estimator = HeadPoseEstimator()
    mtcnn = FakeMTCNN(lambda image: [([80.0, 50.0, 120.0, 150.0], 0.99)])
    estimator.attach(mtcnn, loaded["headpose"].model, CPU, "fp32")
    seen = {}
    hook = estimator.model.register_forward_pre_hook(lambda m, args: capture(seen, "crops", args[0].clone()))
    image = red_blue(200, 200)
    try:
        with pytest.raises(Captured):
            estimator([image])
    finally:
        hook.remove()
    (batch,) = mtcnn.batches
    assert batch.dtype == np.uint8 and np.array_equal(batch, image[None])  # RGB, unscaled
    crops = seen["crops"]
    assert crops.dtype == torch.float32 and crops.shape == (1, 3, 224, 224)
    # Box grown 20 % per side: x 72..128, so the red/blue edge (x=100) lands at 28/56 of the crop = column 112.
    for column in (0, 100):
        assert crops[0, :, 5, column].tolist() == pytest.approx(RED_NORMALISED, abs=1e-5)
    for column in (124, 223):
        assert crops[0, :, 200, column].tolist() == pytest.approx(BLUE_NORMALISED, abs=1e-5)


# --- fakes returning known detections ----------------------------------------------------------------------


class FakeBackbone(nn.Module):
    def forward(self, x):
        return OrderedDict(x=x)


class FakeRPN(nn.Module):
    def forward(self, images, features, targets=None):
        return [torch.zeros(0, 4) for _ in images.image_sizes], {}


class FakeHeads(nn.Module):
    """Returns fixed detections in the resized image's pixels, as torchvision's heads do."""

    def __init__(self, detections):
        super().__init__()
        self.detections = detections
        self.image_shapes = None

    def forward(self, features, proposals, image_shapes, targets=None):
        self.image_shapes = image_shapes
        return [{key: value.clone() for key, value in d.items()} for d in self.detections], {}


def with_fake_parts(module, spec_name, detections):
    """A real torchvision model (real transform: resize and rescale) whose backbone, RPN and heads are fakes."""
    model = weights.SPECS[spec_name].build(min_size=240, box_score_thresh=score_floor(module.score))
    module.attach(model, CPU, "fp32")
    module.model.backbone, module.model.rpn = FakeBackbone(), FakeRPN()
    module.model.roi_heads = FakeHeads(detections)
    return module


def test_object_class_filter_score_threshold_and_original_pixels():
    apple, banana, person = (COCO_CATEGORIES.index(name) for name in ("apple", "banana", "person"))
    detections = {
        "boxes": torch.tensor(
            [[20, 40, 100, 120], [0, 0, 50, 50], [2, 2, 8, 8], [10, 10, 300, 230], [4, 6, 8, 10]], dtype=torch.float32
        ),
        "scores": torch.tensor([0.9, 0.85, 0.8499, 0.99, 0.97]),
        "labels": torch.tensor([apple, apple, apple, banana, person]),
    }
    detector = with_fake_parts(ObjectDetector("mobilenet"), "fasterrcnn_mobilenet_v3_large_fpn", [detections])
    (result,) = detector([red_blue(120, 160)])
    assert detector.model.roi_heads.image_shapes == [(240, 320)]
    assert isinstance(result, ObjectDetection)
    assert result.model_dump() == {
        "pred_boxes": [[10.0, 20.0, 50.0, 60.0], [0.0, 0.0, 25.0, 25.0]],
        "scores": [pytest.approx(0.9), pytest.approx(0.85)],
        "labels": ["apple", "apple"],
        "selected": None,
    }
    assert all(type(v) is float for box in result.pred_boxes for v in box) and all(
        type(s) is float for s in result.scores
    )

    several = with_fake_parts(
        ObjectDetector("mobilenet", classes=("apple", "banana")), "fasterrcnn_mobilenet_v3_large_fpn", [detections]
    )
    assert several([red_blue(120, 160)])[0].labels == ["apple", "apple", "banana"]
    every = with_fake_parts(
        ObjectDetector("mobilenet", classes=("any",)), "fasterrcnn_mobilenet_v3_large_fpn", [detections]
    )
    assert every([red_blue(120, 160)])[0].labels == ["apple", "apple", "banana"]  # never the person


def test_keypoints_in_coco_order_and_original_pixels():
    index = torch.arange(17, dtype=torch.float32)
    people = torch.stack([torch.stack([2 * index, 4 * index, torch.ones(17)], dim=1), torch.ones(17, 3)])
    detections = {
        "boxes": torch.tensor([[20, 40, 100, 200], [0, 0, 10, 10]], dtype=torch.float32),
        "scores": torch.tensor([0.95, 0.5]),
        "labels": torch.tensor([1, 1]),
        "keypoints": people,
        "keypoints_scores": torch.stack([index / 10, index]),
    }
    detector = with_fake_parts(KeypointDetector(), "keypointrcnn_resnet50_fpn", [detections])
    (result,) = detector([red_blue(120, 160)])
    assert isinstance(result, KeypointDetection) and result.selected is None
    assert result.pred_boxes == [[10.0, 20.0, 50.0, 100.0]]
    assert result.scores == [pytest.approx(0.95)]
    assert result.pred_keypoints == [[[k, 2.0 * k, pytest.approx(k / 10)] for k in range(17)]]


def test_score_threshold_inside_torchvision_keeps_the_same_detections():
    """box_score_thresh = threshold gives exactly what thresh 0.05 + filtering afterwards gives."""
    heads = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"].build().roi_heads
    generator = torch.Generator().manual_seed(0)
    centres = torch.rand(400, 2, generator=generator) * 200 + 100
    sizes = torch.rand(400, 2, generator=generator) * 80 + 20
    proposals = [torch.cat([centres - sizes / 2, centres + sizes / 2], dim=1)]
    logits = torch.randn(400, 91, generator=generator) * 5
    deltas = torch.randn(400, 91 * 4, generator=generator) * 0.2

    def detections(threshold, floor):
        heads.score_thresh = floor
        (boxes,), (scores,), (labels,) = heads.postprocess_detections(logits, deltas, proposals, [(480, 640)])
        keep = scores >= threshold
        return boxes[keep], scores[keep], labels[keep]

    filtered_after = detections(0.85, 0.05)
    inside = detections(0.85, score_floor(0.85))
    assert len(filtered_after[0]) > 10
    for after, early in zip(filtered_after, inside, strict=True):
        assert torch.equal(after, early)


def test_loaded_modules_threshold_inside_torchvision(loaded):
    assert loaded["object"].model.roi_heads.score_thresh == score_floor(0.85)
    assert loaded["keypoints"].model.roi_heads.score_thresh == score_floor(0.85)
    assert score_floor(0.85) < 0.85 and np.float32(score_floor(0.85)) < np.float32(0.85)


def test_face_box_grows_20_percent_per_side_and_is_clipped():
    assert crop_box([50, 50, 100, 150], 300, 300) == (40, 30, 110, 170)
    assert crop_box([10, 20, 50, 120], 200, 200) == (2, 0, 58, 140)
    assert crop_box([180, 150, 200, 200], 200, 200) == (176, 140, 200, 200)
    assert crop_box([10.5, 20.2, 30.5, 40.2], 200, 200) == (6, 16, 35, 45)


def test_bins_to_degrees():
    assert bins_to_degrees(torch.zeros(1, 66)).tolist() == pytest.approx([32.5 * 3 - 99])
    for k in (0, 33, 65):
        one_hot = torch.full((1, 66), -1e4)
        one_hot[0, k] = 0.0
        assert bins_to_degrees(one_hot).tolist() == pytest.approx([3 * k - 99])


class FakeHopenet(nn.Module):
    """Yaw bin 33 + crop index, pitch bin 40, roll bin 20, as near one-hot logits."""

    def __init__(self):
        super().__init__()
        self.fc_yaw, self.fc_pitch, self.fc_roll = nn.Identity(), nn.Identity(), nn.Identity()
        self.batch_sizes = []

    def forward(self, x):
        self.batch_sizes.append(len(x))

        def one_hot(bins):
            logits = torch.full((len(x), 66), -1e4)
            logits[torch.arange(len(x)), bins] = 0.0
            return logits

        return (
            one_hot(33 + torch.arange(len(x))),
            one_hot(torch.full((len(x),), 40)),
            one_hot(torch.full((len(x),), 20)),
        )


def test_headpose_faces_per_image_probability_filter_and_one_hopenet_batch():
    a, b, c = np.zeros((100, 100, 3), np.uint8), np.full((80, 120, 3), 1, np.uint8), np.full((100, 100, 3), 2, np.uint8)
    faces = {
        0: [([10.0, 10.0, 40.0, 50.0], 0.99), ([60.0, 60.0, 70.0, 70.0], 0.94)],
        1: [([5.0, 5.0, 30.0, 30.0], 0.97)],
        2: [],
    }
    mtcnn = FakeMTCNN(lambda image: faces[int(image[0, 0, 0])])
    estimator = HeadPoseEstimator(face_prob=0.95)
    hopenet = FakeHopenet()
    estimator.attach(mtcnn, hopenet, CPU, "fp32")
    result = estimator([a, b, c])
    assert [len(batch) for batch in mtcnn.batches] == [2, 1]  # images of equal size go to MTCNN together
    assert hopenet.batch_sizes == [2]  # every face crop of the batch in one Hopenet call
    assert [[face.model_dump() for face in faces] for faces in result] == [
        [{"yaw": 0.0, "pitch": 21.0, "roll": -39.0, "box": [10.0, 10.0, 40.0, 50.0], "score": pytest.approx(0.99)}],
        [{"yaw": 3.0, "pitch": 21.0, "roll": -39.0, "box": [5.0, 5.0, 30.0, 30.0], "score": pytest.approx(0.97)}],
        [],
    ]
    assert all(isinstance(face, HeadPose) for faces in result for face in faces)


# --- real MTCNN, reduced precision, odd calls --------------------------------------------------------------


def test_mtcnn_for_real_on_the_astronaut(loaded, astronaut_path):
    image = np.asarray(Image.open(astronaut_path).convert("RGB"))
    # Two sizes in one batch: MTCNN runs once per size; the smaller image's pyramid differs, so its box does too.
    result = loaded["headpose"]([image, np.ascontiguousarray(image[:400])])
    assert [len(faces) for faces in result] == [1, 1]
    face = result[0][0]
    assert face.box == pytest.approx([181.1, 62.2, 267.7, 172.1], abs=0.1)
    assert face.score > 0.999
    assert all(-99 <= angle <= 99 for angle in (face.yaw, face.pitch, face.roll))
    assert result[1][0].box == pytest.approx(face.box, abs=4)


def test_bf16_runs_heads_in_float32_and_returns_plain_floats(standin_torch_home):
    detector = KeypointDetector(score=0.0, min_size=160)
    detector.load(CPU, "bf16")
    detector.model.roi_heads.detections_per_img = 2  # random weights: keep the keypoint head's work small
    dtypes = []
    hook = detector.model.roi_heads.box_predictor.register_forward_hook(
        lambda m, args, out: dtypes.extend(t.dtype for t in out)
    )
    (result,) = detector([red_blue(120, 160)])
    hook.remove()
    assert dtypes == [torch.float32, torch.float32]
    assert detector.model.backbone.body.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    assert result.pred_boxes and all(type(v) is float for box in result.pred_boxes for v in box)
    assert all(type(v) is float for person in result.pred_keypoints for point in person for v in point)


def test_empty_batch_and_unloaded_and_wrong_images(loaded):
    assert loaded["object"]([]) == [] and loaded["headpose"]([]) == []
    with pytest.raises(RuntimeError, match=r"KeypointDetector.load\(\) must be called first"):
        KeypointDetector()([red_blue(10, 10)])
    with pytest.raises(ValueError, match="RGB uint8 HxWx3 arrays, got shape \\(10, 10\\) dtype uint8"):
        loaded["object"]([np.zeros((10, 10), np.uint8)])


# --- speed-ups that must not change the results ---------------------------------------------------------


def _randomised_norms(model: nn.Module, seed: int = 0) -> nn.Module:
    """Batch norms with non-trivial statistics and affine parameters, so folding them is really tested."""
    generator = torch.Generator().manual_seed(seed)
    for module in model.modules():
        if isinstance(module, (nn.BatchNorm2d, FrozenBatchNorm2d)):
            for name in ("running_mean", "bias"):
                getattr(module, name).data.copy_(torch.rand(module.running_mean.shape, generator=generator) - 0.5)
            for name in ("running_var", "weight"):
                getattr(module, name).data.copy_(torch.rand(module.running_var.shape, generator=generator) + 0.5)
    return model


def _frozen(module: nn.Module) -> nn.Module:
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, FrozenBatchNorm2d(child.num_features, eps=0.0))
        else:
            _frozen(child)
    return module


def test_folding_batch_norms_keeps_fp32_outputs():
    """Bottlenecks (convN/bnN, downsample) with frozen norms, and Conv2dNormActivation with eval BatchNorm2d."""
    torch.manual_seed(0)
    downsample = nn.Sequential(nn.Conv2d(16, 64, 1, bias=False), nn.BatchNorm2d(64))
    model = nn.Sequential(
        Conv2dNormActivation(3, 16, 3),
        _frozen(Bottleneck(16, 16, downsample=downsample)),
        Bottleneck(64, 16),
        nn.Conv2d(64, 8, 3, bias=True),
        nn.BatchNorm2d(8),
    )
    _randomised_norms(model).eval()
    image = torch.rand(2, 3, 40, 48)
    with torch.inference_mode():
        before = model(image)
        assert fold_batch_norms(model) == 1 + 4 + 3 + 1
        after = model(image)
    assert not [m for m in model.modules() if isinstance(m, (nn.BatchNorm2d, FrozenBatchNorm2d))]
    assert torch.allclose(after, before, rtol=1e-4, atol=1e-4 * float(before.abs().max()))


def test_folding_leaves_batch_norms_it_cannot_fold():
    training = nn.Sequential(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4))  # uses batch statistics
    unpaired = nn.Sequential(nn.ReLU(), nn.BatchNorm2d(4)).eval()  # nothing to fold into
    assert fold_batch_norms(training) == 0 and fold_batch_norms(unpaired) == 0
    assert isinstance(training[1], nn.BatchNorm2d) and isinstance(unpaired[1], nn.BatchNorm2d)


@pytest.mark.skipif(
    not fused_convolutions_available(),
    reason=f"oneDNN has no bf16 convolution here ({cpu_capability().describe()}; it needs AVX-512 or AVX-NE-CONVERT)",
)
def test_fused_bf16_convolutions_compute_what_autocast_does():
    """conv + ReLU in Sequentials and whole Bottlenecks (shortcut add included) as oneDNN bf16 post-ops."""
    torch.manual_seed(0)
    downsample = nn.Sequential(nn.Conv2d(16, 64, 1, bias=False), nn.BatchNorm2d(64))
    model = nn.Sequential(
        Conv2dNormActivation(3, 16, 3),
        Bottleneck(16, 16, downsample=downsample),
        Bottleneck(64, 16),
        nn.Conv2d(64, 8, 1),
    )
    _randomised_norms(model).eval()
    fold_batch_norms(model)
    model.to(memory_format=torch.channels_last)
    image = torch.rand(2, 3, 40, 48)
    with torch.inference_mode():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            expected = model(image).float()
        plain = model(image)
        assert fuse_convolutions(model) == 1 + 3 + 3
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got = model(image)
        outside_autocast = model(image)
    assert isinstance(model[0][0], FusedConv2d) and isinstance(model[0][2], nn.Identity)
    assert isinstance(model[1].conv3, FusedConv2d) and not isinstance(model[3], FusedConv2d)
    assert got.dtype == torch.bfloat16
    assert torch.allclose(got.float(), expected, rtol=0.05, atol=0.05 * float(expected.abs().max()))
    assert torch.allclose(outside_autocast, plain, rtol=1e-5, atol=1e-5)


def test_loaded_modules_have_their_batch_norms_folded(loaded):
    for role in ("object", "keypoints"):
        assert not [m for m in loaded[role].model.modules() if isinstance(m, (nn.BatchNorm2d, FrozenBatchNorm2d))]
    assert not [m for m in loaded["headpose"].model.modules() if isinstance(m, nn.BatchNorm2d)]


def _rois(count: int, generator: torch.Generator) -> torch.Tensor:
    """RoIs on two images of 100x136 px, a few of them partly or wholly outside, tiny or degenerate."""
    corner = torch.rand(count, 2, generator=generator) * torch.tensor([130.0, 95.0]) - 3
    boxes = torch.cat([corner, corner + torch.rand(count, 2, generator=generator) * 50], dim=1)
    boxes[:5] = torch.tensor(
        [[0, 0, 136, 100], [-10, -10, 150, 120], [130, 95, 160, 125], [50, 50, 50.1, 50.1], [0, 0, 1, 1]]
    )
    return torch.cat([torch.randint(0, 2, (count, 1), generator=generator).float(), boxes], dim=1)


def _single_level(features, rois, output_size, sampling_ratio):
    level_of_roi = torch.zeros(rois.shape[0], dtype=torch.int64)
    return roi_align([features], rois, level_of_roi, output_size, [0.25], sampling_ratio)


@pytest.mark.parametrize(("output_size", "sampling_ratio"), [((7, 7), 2), ((14, 14), 2), ((3, 5), 1), ((7, 7), 3)])
def test_roi_align_equals_torchvisions(output_size, sampling_ratio):
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(2, 8, 25, 34, generator=generator)
    rois = _rois(300, generator)
    expected = torchvision_roi_align(features, rois, output_size, 0.25, sampling_ratio)
    got = _single_level(features, rois, output_size, sampling_ratio)
    assert got.shape == expected.shape and got.dtype == torch.float32
    assert torch.allclose(got, expected, atol=1e-5)
    channels_last = _single_level(features.contiguous(memory_format=torch.channels_last), rois, output_size, 2)
    assert torch.allclose(channels_last, torchvision_roi_align(features, rois, output_size, 0.25, 2), atol=1e-5)
    assert _single_level(features, rois[:0], output_size, sampling_ratio).shape == (0, 8, *output_size)


def test_roi_align_in_bf16_returns_bf16():
    generator = torch.Generator().manual_seed(1)
    features = torch.randn(2, 8, 25, 34, generator=generator).bfloat16()
    rois = _rois(50, generator)
    got = _single_level(features, rois, (7, 7), 2)
    expected = torchvision_roi_align(features.float(), rois, (7, 7), 0.25, 2)
    assert got.dtype == torch.bfloat16
    assert torch.allclose(got.float(), expected, atol=2e-2)


def test_fast_multiscale_roi_align_equals_torchvisions():
    generator = torch.Generator().manual_seed(2)
    features = OrderedDict(
        (str(level), torch.randn(2, 8, 200 // 2**level, 272 // 2**level, generator=generator)) for level in range(4)
    )
    boxes = []
    for _ in range(2):
        corner = torch.rand(60, 2, generator=generator) * 700
        boxes.append(torch.cat([corner, corner + torch.rand(60, 2, generator=generator) * 400 + 1], dim=1))
    features["pool"] = torch.randn(2, 8, 13, 17, generator=generator)  # not pooled, like FPN's extra level
    expected = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)(features, boxes, [(800, 1067)] * 2)
    pooler = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)
    assert use_fast_roi_align(pooler) == 1
    got = pooler(features, boxes, [(800, 1067)] * 2)
    assert torch.allclose(got, expected, atol=1e-5)
    assert pooler(features, [box[:0] for box in boxes], [(800, 1067)] * 2).shape == (0, 8, 7, 7)
    small = [torch.cat([box[:, :2], box[:, :2] + 8], dim=1) for box in boxes]  # all on the finest level
    expected = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)(features, small, [(800, 1067)] * 2)
    assert torch.allclose(pooler(features, small, [(800, 1067)] * 2), expected, atol=1e-5)


@pytest.fixture
def lively_mobilenet(standin_weights, tmp_path, monkeypatch, astronaut_path) -> np.ndarray:
    """TORCH_HOME with a mobilenet stand-in that detects something on the astronaut (returned, at 128 px).

    Randomly initialised, its depthwise convolutions shrink every feature to about 1e-8, so all proposals and
    scores are near-ties and which boxes are kept depends on float noise: the order of a sum, which differs
    between CPUs (AVX2 and AVX-512 kernels). Here every batch norm is set to the statistics of its input on the
    frame (features of order one), and the class logits are spread 30 times wider, so scores range over 0..1."""
    image = np.ascontiguousarray(np.asarray(Image.open(astronaut_path).convert("RGB"))[::4, ::4])
    spec = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"]
    model = spec.build(min_size=160).eval()  # the size the test runs at: the statistics are the test's
    model.load_state_dict(torch.load(standin_weights.files[spec.name], weights_only=True))

    def calibrate(norm, args):
        norm.running_mean.copy_(args[0].mean((0, 2, 3)))
        norm.running_var.copy_(args[0].var((0, 2, 3)))

    hooks = [m.register_forward_pre_hook(calibrate) for m in model.modules() if isinstance(m, FrozenBatchNorm2d)]
    with torch.no_grad():
        model.backbone(model.transform([torch.from_numpy(image).permute(2, 0, 1) / 255])[0].tensors)
        model.roi_heads.box_predictor.cls_score.weight.mul_(30)
    for hook in hooks:
        hook.remove()
    home = tmp_path / "torch_home"
    (home / "hub" / "checkpoints").mkdir(parents=True)
    torch.save(model.state_dict(), home / "hub" / "checkpoints" / spec.file_name)
    monkeypatch.setenv("TORCH_HOME", str(home))
    return image


def test_mobilenet_detector_gives_the_same_boxes_with_the_speedups(lively_mobilenet):
    """Its FPN pools two named levels (and has a `pool` level): the vectorised RoIAlign must pick the same. The
    detections are compared as sets (paired by class and box), under the top-100 cut."""
    image = lively_mobilenet
    detector = ObjectDetector("mobilenet", classes=["any"], score=0.5, min_size=160)
    detector.load(CPU, "fp32")
    spec = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"]
    plain = spec.build(box_score_thresh=score_floor(0.5), min_size=160)
    plain.load_state_dict(torch.load(spec.path(), weights_only=True))
    with torch.inference_mode():
        expected = plain.eval()([torch.from_numpy(image).permute(2, 0, 1).float() / 255])[0]
    (result,) = detector([image])
    names = [COCO_CATEGORIES[label] for label in expected["labels"].tolist()]
    detections = zip(names, expected["boxes"].tolist(), expected["scores"].tolist(), strict=True)
    twins = [detection for detection in detections if detection[0] != "person"]
    assert 5 < len(twins) and len(expected["boxes"]) < plain.roi_heads.detections_per_img
    assert len(pair_detections(detections_of(result), twins, threshold=0.5)) > 5
    detector.load(CPU, "bf16")
    (reduced,) = detector([image])
    assert reduced.pred_boxes and all(type(v) is float for box in reduced.pred_boxes for v in box)
