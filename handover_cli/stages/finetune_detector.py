"""`handover finetune-detector`: fine-tune torchvision Faster R-CNN on the chosen categories of a COCO-format
data set (the paper: COCO 2017 apples, 6000 iterations, batch 2, lr 1e-4), with a held-out box AP, into a checkpoint
that `handover extract --detector-weights` loads.

Recipe: the COCO weights from the hub cache; a new box predictor with one class per chosen category plus the
background, whose rows start from the COCO predictor's rows of the same names (a COCO category keeps what the COCO
detector knew of it); torchvision's default fine-tuning freeze (stem and first stages of the backbone, as
`trainable_backbone_layers=3`) and every batch norm frozen (batches of 2 give no usable statistics); SGD with
momentum, a linear warm-up, random horizontal flips. `finetune_coco` reads the data, `finetune_model` builds,
trains and scores the detector; this module checks the options and writes the run.
"""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from handover_cli.config import FinetuneConfig, build
from handover_cli.console import QUIET, Reporter
from handover_cli.devices import resolve_device
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_bytes, atomic_write_json, ensure_dir
from handover_cli.perception.objects import ARCHS
from handover_cli.schemas import DetectorMetrics, DetectorRunConfig, input_file
from handover_cli.stages.finetune_coco import load_coco_subset, split_samples
from handover_cli.stages.finetune_model import box_ap, build_detector, train_detector

CHECKPOINT = "detector.pt"
CHECKPOINT_FORMAT = 1
LOSS_WINDOW = 50


def finetune_config(**options: Any) -> FinetuneConfig:
    """A checked FinetuneConfig from command-line values (those not given: the field's default); a bad value is a
    ConfigError naming the field."""
    if "arch" in options:
        parse_arch(options["arch"])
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
