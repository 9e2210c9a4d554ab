"""`handover finetune-detector`: fine-tune torchvision Faster R-CNN on the chosen categories of a COCO-format
data set (the paper: COCO 2017 apples, 6000 iterations, batch 2, lr 1e-4), with a held-out box AP, into a checkpoint
that `handover extract --detector-weights` loads.

Recipe: the COCO weights from the hub cache; a new box predictor with one class per chosen category plus the
background, whose rows start from the COCO predictor's rows of the same names (a COCO category keeps what the COCO
detector knew of it); torchvision's default fine-tuning freeze (stem and first stages of the backbone, as
`trainable_backbone_layers=3`) and every batch norm frozen (batches of 2 give no usable statistics); SGD with
momentum, a linear warm-up, random horizontal flips.
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError
from torch import nn
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor
from torchvision.transforms.functional import pil_to_tensor

from handover_cli.config import FinetuneConfig, build
from handover_cli.console import QUIET, Reporter
from handover_cli.devices import resolve_device
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_bytes, atomic_write_json, ensure_dir, read_json
from handover_cli.perception.objects import ARCHS
from handover_cli.perception.weights import load_torchvision_state, spec
from handover_cli.schemas import DetectorMetrics, DetectorRunConfig, input_file
from handover_cli.vocab import COCO_CATEGORIES

CHECKPOINT = "detector.pt"
CHECKPOINT_FORMAT = 1
# Backbone stages left trainable when starting from COCO weights (torchvision's default for fine-tuning).
TRAINABLE_BACKBONE_LAYERS = 3
LOSS_WINDOW = 50


# --- the COCO subset ------------------------------------------------------------------------------------------


@dataclass
class Sample:
    image_id: int
    file: Path
    width: int
    height: int
    boxes: list[list[float]] = field(default_factory=list)  # [x1, y1, x2, y2], not crowd
    labels: list[int] = field(default_factory=list)  # 1..K, the detector's class indices
    annotations: list[dict] = field(default_factory=list)  # the file's own, crowd included, for evaluation


@dataclass
class CocoSubset:
    path: Path
    categories: list[dict]  # the chosen categories' COCO entries, in the order asked for
    samples: list[Sample]


def _field(path: Path, item: dict, where: str, name: str):
    if not isinstance(item, dict) or name not in item:
        raise InputError(f"{path}: {where}: field {name!r} is missing")
    return item[name]


def load_coco_subset(coco_path: Path, images_dir: Path, categories: Sequence[str]) -> CocoSubset:
    """The images holding at least one box of `categories`, with those boxes; every problem as one line."""
    coco_path, images_dir = Path(coco_path), Path(images_dir)
    data = read_json(coco_path, "COCO annotation file")
    missing_keys = [
        key for key in ("images", "annotations", "categories") if not isinstance(data, dict) or key not in data
    ]
    if missing_keys:
        raise InputError(
            f"{coco_path}: not a COCO annotation file (missing {', '.join(repr(key) for key in missing_keys)}); "
            "give an instances_*.json with images, annotations and categories"
        )
    by_name = {}
    for index, category in enumerate(data["categories"]):
        by_name.setdefault(str(_field(coco_path, category, f"categories[{index}]", "name")), category)
        _field(coco_path, category, f"categories[{index}]", "id")
    for name in categories:
        if name not in by_name:
            raise InputError(f"{coco_path}: category {name!r} is not in it; available: {', '.join(by_name)}")
    if len(set(categories)) != len(categories):
        raise InputError(f"--category: {', '.join(categories)}: each category once")
    chosen = [by_name[name] for name in categories]
    label_of = {category["id"]: index + 1 for index, category in enumerate(chosen)}

    images = {}
    for index, image in enumerate(data["images"]):
        where = f"images[{index}]"
        images[_field(coco_path, image, where, "id")] = (
            str(_field(coco_path, image, where, "file_name")),
            int(_field(coco_path, image, where, "width")),
            int(_field(coco_path, image, where, "height")),
        )
    samples: dict[int, Sample] = {}
    for index, annotation in enumerate(data["annotations"]):
        where = f"annotations[{index}]"
        category_id = _field(coco_path, annotation, where, "category_id")
        if category_id not in label_of:
            continue
        image_id = _field(coco_path, annotation, where, "image_id")
        bbox = _field(coco_path, annotation, where, "bbox")
        if image_id not in images:
            raise InputError(f"{coco_path}: {where}: image_id {image_id!r} is not in 'images'")
        if not (isinstance(bbox, list) and len(bbox) == 4):
            raise InputError(f"{coco_path}: {where}: bbox must be [x, y, width, height]")
        file_name, width, height = images[image_id]
        sample = samples.setdefault(image_id, Sample(image_id, images_dir / file_name, width, height))
        x, y, w, h = (float(v) for v in bbox)
        sample.annotations.append({**annotation, "area": float(annotation.get("area", w * h))})
        if not annotation.get("iscrowd", 0) and w > 1 and h > 1:
            sample.boxes.append([x, y, x + w, y + h])
            sample.labels.append(label_of[category_id])
    usable = [samples[image_id] for image_id in images if image_id in samples and samples[image_id].boxes]
    if not usable:
        raise InputError(f"{coco_path}: no boxes of {', '.join(categories)} in it; nothing to train on")
    if not images_dir.is_dir():
        raise InputError(f"{images_dir}: no such folder; give the folder holding the COCO images")
    absent = [sample.file for sample in usable if not sample.file.is_file()]
    if absent:
        raise InputError(
            f"{images_dir}: {len(absent)} of the subset's {len(usable)} images are missing, first: {absent[0].name}; "
            "give the folder holding the annotation file's images"
        )
    return CocoSubset(coco_path, chosen, usable)


def split_samples(samples: list[Sample], val_fraction: float, seed: int) -> tuple[list[Sample], list[Sample]]:
    """A seeded held-out part of the images (none when val_fraction is 0)."""
    n_val = int(round(val_fraction * len(samples)))
    if val_fraction > 0:
        n_val = max(1, n_val)
        if n_val >= len(samples):
            raise InputError(
                f"--val-fraction {val_fraction}: the subset has {len(samples)} image(s), too few to hold some out; "
                "use --val-fraction 0 or more images"
            )
    order = np.random.default_rng(seed).permutation(len(samples))
    val = sorted(order[:n_val].tolist())
    train = sorted(order[n_val:].tolist())
    return [samples[i] for i in train], [samples[i] for i in val]


def read_image(sample: Sample) -> torch.Tensor:
    """RGB float CHW in [0, 1], as torchvision's detectors expect."""
    try:
        with Image.open(sample.file) as image:
            image = ImageOps.exif_transpose(image).convert("RGB")
            return pil_to_tensor(image).float() / 255.0
    except (UnidentifiedImageError, OSError) as err:
        raise InputError(f"{sample.file}: cannot decode the image ({err})") from err


# --- the model ------------------------------------------------------------------------------------------------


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


# --- training and evaluation ----------------------------------------------------------------------------------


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


def finetune_config(**options: Any) -> FinetuneConfig:
    """A checked FinetuneConfig from command-line values; a bad value is a ConfigError naming the field."""
    values = {name: str(value) if isinstance(value, Path) else value for name, value in options.items()}
    return build(FinetuneConfig, **values)


def finetune_detector(config: FinetuneConfig, output: Path, reporter: Reporter = QUIET) -> DetectorMetrics:
    """Fine-tune, evaluate on the held-out images, and write detector.pt, config.json and metrics.json."""
    started = time.perf_counter()
    subset = load_coco_subset(Path(config.coco), Path(config.images), config.categories)
    train, val = split_samples(subset.samples, config.val_fraction, config.seed)
    ensure_dir(output)
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    model = build_detector(config, config.categories).to(device)
    reporter.notice(
        f"{config.arch} detector for {', '.join(config.categories)}: {len(train)} training images, "
        f"{len(val)} held out, {config.iterations} iterations of batch {config.batch_size} on {device}"
    )
    losses = train_detector(model, train, config, device, reporter)
    metrics_values = box_ap(model, subset, val, device, reporter)
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "state_dict": {name: value.cpu() for name, value in model.state_dict().items()},
        "arch": config.arch,
        "torchvision_model": ARCHS[config.arch],
        "categories": ["__background__", *config.categories],
        "coco_category_ids": [int(category["id"]) for category in subset.categories],
        "min_size": config.min_size,
        "max_size": config.max_size,
        "config": config.model_dump(),
    }
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    atomic_write_bytes(Path(output) / CHECKPOINT, buffer.getvalue())
    inputs = [input_file(Path(config.coco))]
    run_config = DetectorRunConfig(finetune=config)
    run_config.meta.config, run_config.meta.inputs = config.model_dump(), inputs
    atomic_write_json(Path(output) / "config.json", run_config)
    metrics = DetectorMetrics(
        arch=config.arch,
        categories=list(config.categories),
        n_train_images=len(train),
        n_train_boxes=sum(len(sample.boxes) for sample in train),
        n_val_images=len(val),
        n_val_boxes=sum(len(sample.boxes) for sample in val),
        iterations=config.iterations,
        final_loss=float(np.mean(losses[-LOSS_WINDOW:])),
        seconds=round(time.perf_counter() - started, 3),
        **metrics_values,
    )
    metrics.meta.config, metrics.meta.inputs = config.model_dump(), inputs
    atomic_write_json(Path(output) / "metrics.json", metrics)
    ap = "n/a (nothing held out)" if metrics.box_ap is None else f"{metrics.box_ap:.3f}"
    reporter.notice(f"box AP {ap} on {len(val)} held-out images; wrote {Path(output) / CHECKPOINT}")
    return metrics


def parse_arch(name: str) -> str:
    if name not in ARCHS:
        raise InputError(f"--arch {name!r}: choose resnet50 or mobilenet")
    return name
