"""The image baselines: e2e-alexnet, e2e-resnet50, skeleton-resnet50 (tiny frames, one epoch, from scratch)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image
from torchvision.models import alexnet

from handover_cli.console import QUIET
from handover_cli.errors import InputError, MissingWeightsError
from handover_cli.io.store import atomic_write_json
from handover_cli.learning import image_nets, image_pixels
from handover_cli.learning.image_methods import IMAGE_FITS, ImagePredictor
from handover_cli.learning.image_nets import imagenet_weights_path
from handover_cli.learning.methods import METHODS, load_predictor
from handover_cli.schemas import FeatureStore, FrameRecord, KeypointDetection, ObjectDetection, TrainConfig

TINY = {"resolution": 64, "epochs": 1, "batch_size": 4, "pretrained": False}
NO_OBJECT = 5


def tiny_records(n: int = 8) -> list[FrameRecord]:
    """Handovers have a bright box at the top right; frame NO_OBJECT has no object detected."""
    records = []
    for index in range(n):
        label = index % 2
        keypoints = [[10.0 + 2 * j, 20.0 + j + 10 * label, 1.0] for j in range(17)]
        objects = ObjectDetection(pred_boxes=[[30.0, 10.0, 60.0, 30.0]], scores=[0.9], labels=["apple"], selected=0)
        records.append(
            FrameRecord(
                video_name=f"v{index % 4}",
                frame=index,
                file=f"frames/{index}.png",
                width=64,
                height=64,
                label=label,
                object_detection=ObjectDetection() if index == NO_OBJECT else objects,
                keypoint_detection=KeypointDetection(
                    pred_boxes=[[0.0, 0.0, 50.0, 60.0]], scores=[0.9], pred_keypoints=[keypoints], selected=0
                ),
            )
        )
    return records


def write_frames(root, records) -> None:
    rng = np.random.default_rng(0)
    (root / "frames").mkdir(parents=True, exist_ok=True)
    for record in records:
        pixels = rng.integers(0, 60, (64, 64, 3), dtype=np.uint8)
        if record.label:
            pixels[10:30, 30:60] = 250
        Image.fromarray(pixels).save(root / record.file)


@pytest.fixture
def store(tmp_path):
    records = tiny_records()
    write_frames(tmp_path, records)
    image_pixels.clear_caches()
    return tmp_path, records


def config(method: str, **extra) -> TrainConfig:
    return TrainConfig(method=method, representation="image", extra={**TINY, **extra})


@pytest.mark.parametrize("method", sorted(IMAGE_FITS))
def test_each_method_fits_one_epoch_and_predicts(method, store):
    root, records = store
    predictor = METHODS[method](records[:4], config(method), root, QUIET)
    probabilities = predictor.predict_proba(records)
    assert probabilities.shape == (len(records),) and probabilities.dtype == np.float32
    assert ((0 <= probabilities) & (probabilities <= 1)).all()
    assert probabilities[NO_OBJECT] == 0.0  # the no-object rule
    assert len(predictor.history.train_loss) == 1 and np.isfinite(predictor.history.train_loss[0])


def test_checkpoint_round_trip_through_load_predictor(store, tmp_path):
    root, records = store
    predictor = IMAGE_FITS["skeleton-resnet50"](records, config("skeleton-resnet50", freeze_backbone=True), root, QUIET)
    predictor.save(tmp_path / "run")
    loaded = load_predictor(tmp_path / "run")
    assert isinstance(loaded, ImagePredictor) and loaded.config.method == "skeleton-resnet50"
    assert loaded.settings.freeze_backbone
    np.testing.assert_allclose(loaded.predict_proba(records), predictor.predict_proba(records), atol=1e-6)


def test_same_seed_same_model(store):
    root, records = store
    first = IMAGE_FITS["e2e-alexnet"](records[:4], config("e2e-alexnet"), root, QUIET).predict_proba(records)
    second = IMAGE_FITS["e2e-alexnet"](records[:4], config("e2e-alexnet"), root, QUIET).predict_proba(records)
    np.testing.assert_array_equal(first, second)


def test_no_object_rule_off_predicts_everywhere(store):
    root, records = store
    free = config("e2e-alexnet", freeze_backbone=True).model_copy(update={"no_object_rule": False})
    predictor = IMAGE_FITS["e2e-alexnet"](records, free, root, QUIET)
    assert predictor.predict_proba(records)[NO_OBJECT] > 0


def test_frozen_backbone_computes_features_once_per_image(store, monkeypatch):
    root, records = store
    calls = []
    original = image_nets.ImageClassifier.__init__

    def counting(self, arch):
        original(self, arch)
        forward = self.backbone.forward
        self.backbone.forward = lambda x: calls.append(len(x)) or forward(x)

    monkeypatch.setattr(image_nets.ImageClassifier, "__init__", counting)
    frozen = config("e2e-alexnet", freeze_backbone=True, epochs=3)
    predictor = IMAGE_FITS["e2e-alexnet"](records, frozen, root, QUIET)
    assert sum(calls) == len(records)  # three epochs, one backbone pass per image
    IMAGE_FITS["e2e-alexnet"](records[:6], frozen, root, QUIET)
    assert sum(calls) == len(records)  # a second split of the same images reuses the features
    assert len(predictor.history.train_loss) == 3


def test_pretrained_weights_come_from_the_hub_cache(store, tmp_path, monkeypatch):
    root, records = store
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    path = imagenet_weights_path("alexnet")
    with pytest.raises(MissingWeightsError) as err:
        IMAGE_FITS["e2e-alexnet"](records, config("e2e-alexnet", pretrained=True), root, QUIET)
    assert err.value.lines == [
        f"alexnet-owt-7be5be79.pth (AlexNet_Weights.IMAGENET1K_V1, for e2e-alexnet) is missing: copy it to {path}, "
        "run `handover models fetch alexnet` on a machine with network, "
        "or train from scratch with --no-pretrained (extra pretrained=false)"
    ]
    path.parent.mkdir(parents=True)
    torch.manual_seed(3)
    reference = alexnet(weights=None)
    torch.save(reference.state_dict(), path)
    model = image_nets.ImageClassifier("alexnet")
    image_nets.load_imagenet_backbone(model, "e2e-alexnet")
    assert torch.equal(model.backbone[0][0].weight, reference.features[0].weight)
    assert torch.equal(model.backbone[-2].weight, reference.classifier[4].weight)


def test_bad_inputs(store, tmp_path):
    root, records = store
    legacy = [record.model_copy(update={"file": None}) for record in records]
    with pytest.raises(InputError) as err:
        IMAGE_FITS["e2e-resnet50"](legacy, config("e2e-resnet50"), root, QUIET)
    assert str(err.value) == (
        "frame v0/0: the record has no image file (legacy store); e2e-resnet50 needs the frames: "
        "run `handover extract` on them, or use mlp or skeleton-resnet50"
    )
    (root / records[2].file).unlink()
    with pytest.raises(InputError) as err:
        IMAGE_FITS["e2e-alexnet"](records, config("e2e-alexnet"), root, QUIET)
    assert (
        str(err.value) == f"{root / 'frames/2.png'}: image of frame v2/2 is missing; restore it or re-extract the store"
    )
    with pytest.raises(InputError) as err:
        IMAGE_FITS["e2e-alexnet"](records, config("e2e-alexnet", resolution=32), root, QUIET)
    assert str(err.value).startswith("e2e-alexnet: option 'resolution' 32: must be at least 64 (options: ")
    with pytest.raises(InputError) as err:
        IMAGE_FITS["skeleton-resnet50"](records, config("skeleton-resnet50", colour=1), root, QUIET)
    assert str(err.value).startswith("skeleton-resnet50: option 'colour' 1: Extra inputs are not permitted (options: ")
    negatives = [record.model_copy(update={"label": 0}) for record in records]
    with pytest.raises(InputError) as err:
        IMAGE_FITS["skeleton-resnet50"](negatives, config("skeleton-resnet50"), root, QUIET)
    assert str(err.value) == "the training frames hold one class only (after the no-object rule); label both classes"


def test_skeleton_method_runs_on_a_legacy_store_given_the_frame_size(store):
    root, records = store
    legacy = [record.model_copy(update={"file": None, "width": None, "height": None}) for record in records]
    with pytest.raises(InputError, match="the record has no width/height"):
        IMAGE_FITS["skeleton-resnet50"](legacy, config("skeleton-resnet50"), root, QUIET)
    sized = config("skeleton-resnet50", source_size=[64, 64], freeze_backbone=True)
    assert IMAGE_FITS["skeleton-resnet50"](legacy, sized, root, QUIET).predict_proba(legacy).shape == (8,)


@pytest.mark.slow  # every image method fitted in both protocols: ~30-45 s
def test_all_methods_through_the_eval_command(cli, store, tmp_path):
    root, _ = store
    records = tiny_records(16)
    write_frames(root, records)
    feats = root / "feats.json"
    atomic_write_json(feats, FeatureStore(frames=records))
    options = [f"{name}={value}" for name, value in {**TINY, "freeze_backbone": True}.items()]
    # Both protocols: the second's workers are forked after this process has trained the image methods on torch.
    result = cli("eval", feats, "--method", "all", "--splits", "2", "--epochs", "5", "-o", tmp_path / "eval",
                 "--split-by", "both", "--jobs", "2",
                 *[arg for option in options for arg in ("--image-option", option)])  # fmt: skip
    assert result.exit_code == 0, result.stderr
    for protocol in ("frame", "video"):
        metrics = json.loads((tmp_path / "eval" / protocol / "metrics.json").read_text())
        rows = {(row["representation"], row["method"]) for row in metrics["results"]}
        feature_methods = {("geometry", name) for name in ("mlp", "logreg", "hgb")}
        assert {("image", name) for name in IMAGE_FITS} | feature_methods == rows
        assert metrics["n_splits"] == 2
        assert all(len(row["splits"]) == 2 for row in metrics["results"])


def test_train_stage_saves_an_image_method_run(store, tmp_path):
    from handover_cli.stages.train import train

    root, records = store
    feats = root / "feats.json"
    atomic_write_json(feats, FeatureStore(frames=records))
    metrics = train(feats, tmp_path / "run", config("e2e-alexnet", freeze_backbone=True, epochs=2), QUIET)
    assert metrics.method == "e2e-alexnet" and metrics.epochs_run == 2
    assert metrics.training.n_test == len(records)
    assert (tmp_path / "run" / "curves.png").is_file()
    assert load_predictor(tmp_path / "run").config.extra["epochs"] == 2
