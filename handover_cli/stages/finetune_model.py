"""The detector `finetune-detector` trains and how: torchvision Faster R-CNN in the architecture `extract` loads,
a new box predictor whose rows start from the COCO predictor's rows of the same names, the early backbone and every
batch norm frozen; SGD with momentum, a linear warm-up and random horizontal flips; and the held-out box AP by
pycocotools, overall and per category.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Sequence

import torch
from torch import nn
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor

from handover_cli.console import Reporter
from handover_cli.errors import InputError
from handover_cli.perception.objects import ARCHS
from handover_cli.perception.weights import load_torchvision_state, spec
from handover_cli.schemas import FinetuneConfig
from handover_cli.stages.finetune_coco import CocoSubset, Sample, read_image
from handover_cli.vocab import COCO_CATEGORIES

# Backbone stages left trainable when starting from COCO weights (torchvision's default for fine-tuning).
TRAINABLE_BACKBONE_LAYERS = 3


def _freeze_early_backbone(model: nn.Module, arch: str) -> None:
    """Mirror torchvision's `trainable_backbone_layers=3`: only the last three backbone stages train."""
    body = model.backbone.body
    if arch == "resnet50":
        trainable = ("layer4", "layer3", "layer2")[:TRAINABLE_BACKBONE_LAYERS]
        frozen = [child for name, child in body.named_children() if name not in trainable]
    else:
        blocks = list(body.children())
        stages = [0] + [i for i, block in enumerate(blocks) if getattr(block, "_is_cn", False)] + [len(blocks) - 1]
        frozen = blocks[: stages[len(stages) - TRAINABLE_BACKBONE_LAYERS]]
    for module in frozen:
        for parameter in module.parameters():
            parameter.requires_grad_(False)


def _freeze_batchnorm(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.eval()
            for parameter in module.parameters():
                parameter.requires_grad_(False)


def build_detector(config: FinetuneConfig, categories: Sequence[str]) -> nn.Module:
    """B's architecture (the one `extract` loads into), the COCO weights unless from scratch, a new box predictor."""
    weights = spec(ARCHS[config.arch])
    model = weights.build(
        min_size=config.min_size, max_size=config.max_size, box_batch_size_per_image=config.rois_per_image
    )
    if not config.from_scratch:
        model.load_state_dict(load_torchvision_state(weights))
    old = model.roi_heads.box_predictor
    new = FastRCNNPredictor(old.cls_score.in_features, len(categories) + 1)
    if not config.from_scratch:
        with torch.no_grad():
            for index, name in enumerate(["__background__", *categories]):
                if name in COCO_CATEGORIES:
                    source = COCO_CATEGORIES.index(name)
                    new.cls_score.weight[index] = old.cls_score.weight[source]
                    new.cls_score.bias[index] = old.cls_score.bias[source]
                    new.bbox_pred.weight[4 * index : 4 * index + 4] = old.bbox_pred.weight[4 * source : 4 * source + 4]
                    new.bbox_pred.bias[4 * index : 4 * index + 4] = old.bbox_pred.bias[4 * source : 4 * source + 4]
        _freeze_early_backbone(model, config.arch)
    model.roi_heads.box_predictor = new
    return model


def _batch(samples: Sequence[Sample], generator: torch.Generator, device: torch.device):
    images, targets = [], []
    for sample in samples:
        image = read_image(sample)
        boxes = torch.tensor(sample.boxes, dtype=torch.float32)
        if torch.rand((), generator=generator) < 0.5:
            image = image.flip(-1)
            boxes = torch.stack(
                [image.shape[-1] - boxes[:, 2], boxes[:, 1], image.shape[-1] - boxes[:, 0], boxes[:, 3]], 1
            )
        images.append(image.to(device))
        targets.append({"boxes": boxes.to(device), "labels": torch.tensor(sample.labels, dtype=torch.int64).to(device)})
    return images, targets


def train_detector(
    model: nn.Module, train: list[Sample], config: FinetuneConfig, device: torch.device, reporter: Reporter
) -> list[float]:
    """`config.iterations` SGD steps over shuffled passes of `train`; returns the loss of each iteration."""
    generator = torch.Generator().manual_seed(config.seed)
    parameters = [parameter for parameter in model.parameters() if parameter.requires_grad]
    optimiser = torch.optim.SGD(parameters, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
    warmup = max(1, min(config.warmup_iterations, config.iterations))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda step: min(1.0, (step + 1) / warmup))
    order: list[int] = []
    losses = []
    model.train()
    _freeze_batchnorm(model)
    with reporter.progress(config.iterations, "fine-tuning the detector", unit="iterations") as advance:
        for _ in range(config.iterations):
            picked = []
            while len(picked) < min(config.batch_size, len(train)):
                if not order:
                    order = torch.randperm(len(train), generator=generator).tolist()
                picked.append(train[order.pop()])
            images, targets = _batch(picked, generator, device)
            loss = sum(model(images, targets).values())
            if not math.isfinite(loss.item()):
                raise InputError(f"the training loss became {loss.item()}; lower --lr (now {config.lr})")
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            scheduler.step()
            losses.append(loss.item())
            advance()
    return losses


def box_ap(model: nn.Module, subset: CocoSubset, val: list[Sample], device: torch.device, reporter: Reporter) -> dict:
    """pycocotools bbox AP of `model` on `val`, overall and per category; quiet (pycocotools prints to stdout)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    names = [category["name"] for category in subset.categories]
    empty = {"box_ap": None, "box_ap50": None, "box_ap75": None, "per_category_ap": {name: None for name in names}}
    if not val:
        return empty
    ids = [category["id"] for category in subset.categories]
    ground_truth, detections, next_id = [], [], 1
    for sample in val:
        for annotation in sample.annotations:
            ground_truth.append({**annotation, "id": next_id, "iscrowd": int(annotation.get("iscrowd", 0))})
            next_id += 1
    model.eval()
    with torch.no_grad():
        for sample in reporter.track(val, len(val), "held-out evaluation", unit="images"):
            output = model([read_image(sample).to(device)])[0]
            for box, score, label in zip(
                output["boxes"].tolist(), output["scores"].tolist(), output["labels"].tolist(), strict=True
            ):
                x1, y1, x2, y2 = box
                detections.append(
                    {
                        "image_id": sample.image_id,
                        "category_id": ids[label - 1],
                        "bbox": [x1, y1, x2 - x1, y2 - y1],
                        "score": score,
                    }
                )
    if not detections:
        return {"box_ap": 0.0, "box_ap50": 0.0, "box_ap75": 0.0, "per_category_ap": {name: 0.0 for name in names}}
    with contextlib.redirect_stdout(io.StringIO()):
        truth = COCO()
        truth.dataset = {
            "images": [{"id": s.image_id, "width": s.width, "height": s.height} for s in val],
            "annotations": ground_truth,
            "categories": subset.categories,
        }
        truth.createIndex()
        evaluation = COCOeval(truth, truth.loadRes(detections), "bbox")
        evaluation.evaluate()
        evaluation.accumulate()
        evaluation.summarize()
    precision = evaluation.eval["precision"][:, :, :, 0, -1]  # IoUs x recalls x categories, all areas, 100 dets
    per_category = {}
    for index, name in enumerate(names):
        values = precision[:, :, index]
        values = values[values > -1]
        per_category[name] = float(values.mean()) if values.size else None
    stats = [max(0.0, float(value)) for value in evaluation.stats[:3]]
    return {"box_ap": stats[0], "box_ap50": stats[1], "box_ap75": stats[2], "per_category_ap": per_category}
