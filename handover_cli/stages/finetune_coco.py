"""The fine-tuning data: the images of a COCO-format annotation file that hold at least one box of the chosen
categories, with those boxes (crowd boxes kept for evaluation only), every problem of the file or the image folder
as one line naming where; a seeded held-out part; and images read as the detectors expect them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps, UnidentifiedImageError
from torchvision.transforms.functional import pil_to_tensor

from handover_cli.errors import InputError
from handover_cli.io.store import read_json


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


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _number(path: Path, item: dict, where: str, name: str) -> float:
    value = _field(path, item, where, name)
    if not _is_number(value):
        raise InputError(f"{path}: {where}: field {name!r} must be a finite number, not {value!r}")
    return value


def _chosen_categories(coco_path: Path, listed: list, categories: Sequence[str]) -> list[dict]:
    """The file's category entries of the names in `categories`, in their order, each named once and present."""
    by_name = {}
    for index, category in enumerate(listed):
        by_name.setdefault(str(_field(coco_path, category, f"categories[{index}]", "name")), category)
        _field(coco_path, category, f"categories[{index}]", "id")
    for name in categories:
        if name not in by_name:
            raise InputError(f"{coco_path}: category {name!r} is not in it; available: {', '.join(by_name)}")
    if len(set(categories)) != len(categories):
        raise InputError(f"--categories: {', '.join(categories)}: each category once")
    return [by_name[name] for name in categories]


def load_coco_subset(coco_path: Path, images_dir: Path, categories: Sequence[str]) -> CocoSubset:
    """The images holding at least one box of `categories`, with those boxes; every problem as one line."""
    coco_path, images_dir = Path(coco_path), Path(images_dir)
    data = read_json(coco_path, "COCO annotation file", "give an annotations file such as instances_train2017.json")
    missing_keys = [
        key for key in ("images", "annotations", "categories") if not isinstance(data, dict) or key not in data
    ]
    if missing_keys:
        raise InputError(
            f"{coco_path}: not a COCO annotation file (missing {', '.join(repr(key) for key in missing_keys)}); "
            "give an instances_*.json with images, annotations and categories"
        )
    for key in ("images", "annotations", "categories"):
        if not isinstance(data[key], list):
            raise InputError(f"{coco_path}: {key!r} must be a list, not {type(data[key]).__name__}")
    chosen = _chosen_categories(coco_path, data["categories"], categories)
    label_of = {category["id"]: index + 1 for index, category in enumerate(chosen)}

    images = {}
    for index, image in enumerate(data["images"]):
        where = f"images[{index}]"
        images[_field(coco_path, image, where, "id")] = (
            str(_field(coco_path, image, where, "file_name")),
            int(_number(coco_path, image, where, "width")),
            int(_number(coco_path, image, where, "height")),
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
        if not (isinstance(bbox, list) and len(bbox) == 4 and all(_is_number(value) for value in bbox)):
            raise InputError(f"{coco_path}: {where}: bbox must be [x, y, width, height], four finite numbers")
        file_name, width, height = images[image_id]
        sample = samples.setdefault(image_id, Sample(image_id, images_dir / file_name, width, height))
        x, y, w, h = (float(v) for v in bbox)
        area = _number(coco_path, annotation, where, "area") if "area" in annotation else w * h
        sample.annotations.append({**annotation, "area": float(area)})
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
