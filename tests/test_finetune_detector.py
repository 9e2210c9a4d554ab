"""`handover finetune-detector`: the COCO subset, the held-out box AP, the checkpoint `extract` loads, bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from handover_cli.console import QUIET
from handover_cli.io.store import load_artifact
from handover_cli.perception import weights
from handover_cli.perception.objects import ObjectDetector
from handover_cli.schemas import DetectorMetrics, DetectorRunConfig, FinetuneConfig
from handover_cli.stages.finetune_coco import load_coco_subset
from handover_cli.stages.finetune_model import box_ap, build_detector
from handover_cli.vocab import COCO_CATEGORIES

APPLE, ORANGE = 53, 55
TINY = ["--arch", "mobilenet", "--min-size", "64", "--max-size", "64", "--iterations", "2", "--rois-per-image", "32",
        "--from-scratch"]  # fmt: skip


@pytest.fixture
def coco(tmp_path):
    """Five 64x64 images, each with an apple box; two also with an orange and one with a crowd apple."""
    images_dir = tmp_path / "images"
    images_dir.mkdir()
    rng = np.random.default_rng(0)
    images, annotations = [], []
    for index in range(5):
        pixels = rng.integers(0, 60, (64, 64, 3), dtype=np.uint8)
        pixels[10:30, 20:44] = (220, 30, 30)
        Image.fromarray(pixels).save(images_dir / f"{index:03d}.jpg")
        images.append({"id": 100 + index, "file_name": f"{index:03d}.jpg", "width": 64, "height": 64})
        annotations.append({"id": len(annotations) + 1, "image_id": 100 + index, "category_id": APPLE,
                            "bbox": [20, 10, 24, 20], "area": 480, "iscrowd": 0})  # fmt: skip
        if index < 2:
            annotations.append({"id": len(annotations) + 1, "image_id": 100 + index, "category_id": ORANGE,
                                "bbox": [40, 40, 16, 16], "area": 256, "iscrowd": 0})  # fmt: skip
    annotations.append({"id": len(annotations) + 1, "image_id": 104, "category_id": APPLE,
                        "bbox": [0, 40, 30, 20], "area": 600, "iscrowd": 1})  # fmt: skip
    categories = [{"id": APPLE, "name": "apple"}, {"id": ORANGE, "name": "orange"}, {"id": 52, "name": "banana"}]
    path = tmp_path / "instances.json"
    path.write_text(json.dumps({"images": images, "annotations": annotations, "categories": categories}))
    return path, images_dir


def test_finetune_from_scratch_writes_a_checkpoint_extract_loads(cli, coco, tmp_path):
    annotations, images_dir = coco
    run = tmp_path / "runs" / "apples"
    result = cli("finetune-detector", "--coco", annotations, "--images", images_dir, "--category", "apple",
                 "--category", "orange", "-o", run, "--val-fraction", "0.4", *TINY)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert result.stdout == ""

    metrics = load_artifact(run / "metrics.json", DetectorMetrics)
    assert (metrics.n_train_images, metrics.n_val_images, metrics.iterations) == (3, 2, 2)
    assert metrics.n_train_boxes + metrics.n_val_boxes == 7  # the crowd box is not trained on
    assert metrics.arch == "mobilenet" and metrics.categories == ["apple", "orange"]
    assert 0.0 <= metrics.box_ap <= 1.0 and set(metrics.per_category_ap) == {"apple", "orange"}
    config = load_artifact(run / "config.json", DetectorRunConfig).finetune
    assert config.iterations == 2 and config.from_scratch and config.categories == ["apple", "orange"]

    checkpoint = torch.load(run / "detector.pt", weights_only=True)
    assert checkpoint["arch"] == "mobilenet"
    assert checkpoint["categories"] == ["__background__", "apple", "orange"]
    assert checkpoint["coco_category_ids"] == [APPLE, ORANGE]
    assert checkpoint["state_dict"]["roi_heads.box_predictor.cls_score.weight"].shape[0] == 3

    detector = ObjectDetector("mobilenet", weights_path=run / "detector.pt", classes=["orange"], score=0.0,
                              min_size=64, max_size=64)  # fmt: skip
    detector.load(torch.device("cpu"), "fp32")
    assert detector.categories == ["__background__", "apple", "orange"]
    (detections,) = detector([np.zeros((64, 64, 3), np.uint8)])
    assert set(detections.labels) <= {"orange"}


def test_held_out_box_ap_of_a_perfect_detector_is_one(coco):
    annotations, images_dir = coco
    subset = load_coco_subset(annotations, images_dir, ["apple"])

    class Perfect(nn.Module):
        def __init__(self):
            super().__init__()
            self.calls = 0

        def forward(self, images):
            sample = subset.samples[self.calls]
            self.calls += 1
            boxes = torch.tensor(sample.boxes)
            return [{"boxes": boxes, "scores": torch.ones(len(boxes)), "labels": torch.ones(len(boxes), dtype=int)}]

    result = box_ap(Perfect(), subset, subset.samples, torch.device("cpu"), QUIET)
    assert result["box_ap"] == pytest.approx(1.0)
    assert result["per_category_ap"] == {"apple": pytest.approx(1.0)}
    assert box_ap(Perfect(), subset, [], torch.device("cpu"), QUIET)["box_ap"] is None


def test_coco_start_keeps_the_coco_rows_of_the_chosen_categories(coco, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    spec = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"]
    spec.path().parent.mkdir(parents=True)
    torch.manual_seed(1)
    standin = spec.build().state_dict()
    torch.save(standin, spec.path())
    annotations, images_dir = coco
    config = FinetuneConfig(coco=str(annotations), images=str(images_dir), categories=["orange", "apple"],
                            arch="mobilenet", min_size=64, max_size=64)  # fmt: skip
    model = build_detector(config, config.categories)
    rows = model.roi_heads.box_predictor.cls_score.weight
    coco_rows = standin["roi_heads.box_predictor.cls_score.weight"]
    for index, name in enumerate(["__background__", "orange", "apple"]):
        assert torch.equal(rows[index], coco_rows[COCO_CATEGORIES.index(name)])
    boxes = model.roi_heads.box_predictor.bbox_pred.weight
    assert torch.equal(boxes[8:12], standin["roi_heads.box_predictor.bbox_pred.weight"][4 * APPLE : 4 * APPLE + 4])
    first_block = next(model.backbone.body.children())
    assert not any(parameter.requires_grad for parameter in first_block.parameters())
    assert all(parameter.requires_grad for parameter in model.roi_heads.parameters())


def test_missing_coco_weights_name_the_file(cli, coco, tmp_path):
    annotations, images_dir = coco
    result = cli("finetune-detector", "--coco", annotations, "--images", images_dir, "--category", "apple",
                 "-o", tmp_path / "run", "--arch", "mobilenet")  # fmt: skip
    spec = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"]
    assert result.exit_code == 3
    assert result.stderr == (
        f"error: {spec.file_name} (fasterrcnn_mobilenet_v3_large_fpn) is missing: copy it to {spec.path()}, "
        "or run `handover models fetch fasterrcnn_mobilenet_v3_large_fpn` on a machine with network\n"
    )


def test_bad_inputs_give_one_line(cli, coco, tmp_path):
    annotations, images_dir = coco
    run = tmp_path / "run"

    def error(*args):
        result = cli("finetune-detector", "-o", run, *TINY, *args)
        assert result.exit_code == 1
        assert result.stdout == ""
        return result.stderr

    not_coco = tmp_path / "feats.json"
    not_coco.write_text(json.dumps({"images": [], "frames": []}))
    assert error("--coco", not_coco, "--images", images_dir, "--category", "apple") == (
        f"error: {not_coco}: not a COCO annotation file (missing 'annotations', 'categories'); "
        "give an instances_*.json with images, annotations and categories\n"
    )
    assert error("--coco", annotations, "--images", images_dir, "--category", "pear") == (
        f"error: {annotations}: category 'pear' is not in it; available: apple, orange, banana\n"
    )
    assert error("--coco", annotations, "--images", images_dir, "--category", "banana") == (
        f"error: {annotations}: no boxes of banana in it; nothing to train on\n"
    )
    (images_dir / "001.jpg").unlink()
    (images_dir / "003.jpg").unlink()
    assert error("--coco", annotations, "--images", images_dir, "--category", "apple") == (
        f"error: {images_dir}: 2 of the subset's 5 images are missing, first: 001.jpg; "
        "give the folder holding the annotation file's images\n"
    )
    assert error("--coco", annotations, "--images", tmp_path / "nowhere", "--category", "apple") == (
        f"error: {tmp_path / 'nowhere'}: no such folder; give the folder holding the COCO images\n"
    )
    assert error("--coco", annotations, "--images", images_dir, "--category", "apple", "--arch", "vgg") == (
        "error: --arch 'vgg': choose resnet50 or mobilenet\n"
    )
    assert error("--coco", annotations, "--images", images_dir, "--category", "apple", "--val-fraction", "1.5") == (
        "error: --val-fraction 1.5: must be in [0, 1)\n"
    )
    assert not run.exists()


BAD_BBOX = "annotations[0]: bbox must be [x, y, width, height], four finite numbers"


@pytest.mark.parametrize(
    "where, value, message",
    [
        ("images", 5, "'images' must be a list, not int"),
        ("annotations", {"id": 1}, "'annotations' must be a list, not dict"),
        ("images.0.width", "64px", "images[0]: field 'width' must be a finite number, not '64px'"),
        ("images.0.height", None, "images[0]: field 'height' must be a finite number, not None"),
        ("annotations.0.bbox", ["a", 10, 24, 20], BAD_BBOX),
        ("annotations.0.bbox", [20, 10, float("nan"), 20], BAD_BBOX),
        ("annotations.0.bbox", [20, 10, True, 20], BAD_BBOX),
        ("annotations.0.area", "big", "annotations[0]: field 'area' must be a finite number, not 'big'"),
    ],
)  # fmt: skip
def test_a_value_of_the_wrong_type_is_one_line_naming_its_field(cli, coco, tmp_path, where, value, message):
    annotations, images_dir = coco
    data = json.loads(annotations.read_text())
    *parents, last = where.split(".")
    target = data
    for key in parents:
        target = target[int(key)] if isinstance(target, list) else target[key]
    target[int(last) if isinstance(target, list) else last] = value
    annotations.write_text(json.dumps(data))
    result = cli("finetune-detector", "--coco", annotations, "--images", images_dir, "--category", "apple",
                 "-o", tmp_path / "run", *TINY)  # fmt: skip
    assert (result.exit_code, result.stdout, result.stderr) == (1, "", f"error: {annotations}: {message}\n")
