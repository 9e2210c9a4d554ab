"""Object detection: torchvision Faster R-CNN (COCO), or a fine-tuned checkpoint of the same architecture."""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from handover_cli.config import DEFAULT_DETECTOR, OBJECT_CLASSES, OBJECT_SCORE
from handover_cli.errors import InputError
from handover_cli.perception import weights
from handover_cli.perception.accel import prepare
from handover_cli.perception.base import NotLoadedError, floats, image_tensors, inference, require_weights, score_floor
from handover_cli.schemas import ModelInfo, ObjectDetection
from handover_cli.vocab import COCO_CATEGORIES, PLACEHOLDERS

ARCHS = {"resnet50": "fasterrcnn_resnet50_fpn_v2", "mobilenet": "fasterrcnn_mobilenet_v3_large_fpn"}
ANY = "any"


def resolve_classes(classes: Sequence[str], categories: Sequence[str]) -> list[str]:
    """Requested class names -> the names to keep, checked against the model's categories."""
    if not classes:
        raise InputError("no object class given; name at least one class, or `any`")
    if ANY in classes:  # every class but people
        return [name for name in categories if name not in (*PLACEHOLDERS, "person")]
    valid = [name for name in categories if name not in PLACEHOLDERS]
    for name in classes:
        if name not in valid:
            close = difflib.get_close_matches(name, valid, n=3, cutoff=0.6)
            examples = [other for other in valid if other != "person"][:3]
            hint = f"close matches: {', '.join(close)}" if close else f"e.g. {', '.join(examples)}"
            raise InputError(f"unknown object class {name!r} ({hint}; or `any` for every class but person)")
    return list(dict.fromkeys(classes))


def read_detector_checkpoint(path: Path, arch: str) -> tuple[dict, list[str]]:
    """A fine-tuned checkpoint: a plain state dict (COCO's 91 classes), `{"model": sd}`, `{"state_dict": sd}`,
    or the fine-tuning stage's `{"state_dict": sd, "categories": [...], "arch": "resnet50"|"mobilenet"}`."""
    data = weights.read_checkpoint(path, "detector")
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a detector checkpoint (expected a dict, got {type(data).__name__})")
    state = data.get("state_dict", data.get("model", data))
    categories = data.get("categories", COCO_CATEGORIES)
    if not (isinstance(categories, list) and len(categories) >= 2 and all(isinstance(c, str) for c in categories)):
        raise InputError(f"{path}: 'categories' must be a list of class names, background first")
    if data.get("arch", arch) != arch:
        raise InputError(
            f"{path}: checkpoint is for --detector {data['arch']}, not {arch}; pass --detector {data['arch']}"
        )
    return state, list(categories)


class ObjectDetector:
    """Faster R-CNN; returns every detection of the wanted classes with score >= `score`."""

    role = "object"

    def __init__(
        self,
        arch: str = DEFAULT_DETECTOR,
        weights_path: Path | None = None,
        classes: Sequence[str] = OBJECT_CLASSES,
        score: float = OBJECT_SCORE,
        min_size: int | None = None,
        max_size: int | None = None,
    ):
        if arch not in ARCHS:
            raise InputError(f"unknown detector {arch!r}; use one of {', '.join(ARCHS)}")
        self.arch = arch
        self.spec = weights.SPECS[ARCHS[arch]]
        self.weights_path = Path(weights_path) if weights_path is not None else None
        self.requested = tuple(classes)
        # Checked now against COCO so a typo fails before any loading; a fine-tuned model is re-checked on load.
        self.classes = resolve_classes(self.requested, COCO_CATEGORIES) if self.weights_path is None else []
        self.score = float(score)
        self.sizes = {k: v for k, v in (("min_size", min_size), ("max_size", max_size)) if v is not None}
        self.model: nn.Module | None = None
        self.categories: list[str] = list(COCO_CATEGORIES)

    def models(self) -> list[ModelInfo]:
        if self.weights_path is not None:
            return [ModelInfo(role="object", name=self.spec.name, weights="file", weights_file=str(self.weights_path))]
        return [
            ModelInfo(
                role="object", name=self.spec.name, weights=self.spec.weights.name, weights_file=self.spec.file_name
            )
        ]

    def missing_weights(self) -> list[str]:
        if self.weights_path is None:
            line = self.spec.missing_line()
            return [line] if line else []
        if self.weights_path.is_file():
            return []
        return [f"{self.weights_path.name} (fine-tuned {self.spec.name}) is missing: check the --detector-weights path"]

    def load(self, device: torch.device, precision: str) -> None:
        require_weights(self)
        if self.weights_path is None:
            state, categories, source = weights.load_torchvision_state(self.spec), COCO_CATEGORIES, self.spec.path()
        else:
            state, categories = read_detector_checkpoint(self.weights_path, self.arch)
            source = self.weights_path
        classes = resolve_classes(self.requested, categories)
        # box_score_thresh = the user's threshold (instead of 0.05 and filtering afterwards) gives exactly the same
        # detections >= threshold: a box is only suppressed by NMS in favour of a higher-scoring box of its class,
        # which passes the threshold too, and the top-100 cut keeps the highest scores either way. The box head
        # then hands far fewer boxes on.
        model = self.spec.builder(len(categories), box_score_thresh=score_floor(self.score), **self.sizes)
        weights.load_strict(model, state, source, self.spec.name)
        self.attach(model, device, precision, categories, classes)

    def attach(self, model: nn.Module, device: torch.device, precision: str, categories=None, classes=None) -> None:
        """Use an already built torchvision-style detector (also how tests plug in fakes)."""
        heads = [model.rpn.head.cls_logits, model.rpn.head.bbox_pred, model.roi_heads.box_predictor]
        self.model = prepare(model, device, precision, heads)
        self.device, self.precision = device, precision
        self.categories = list(categories or COCO_CATEGORIES)
        self.classes = list(classes or resolve_classes(self.requested, self.categories))

    def __call__(self, images: list[np.ndarray]) -> list[ObjectDetection]:
        if self.model is None:
            raise NotLoadedError("ObjectDetector.load() must be called first")
        if not images:
            return []
        wanted = {self.categories.index(name) for name in self.classes}
        with inference(self.device, self.precision):
            outputs = self.model(image_tensors(images, self.device))
        results = []
        for output in outputs:
            boxes, scores, labels = floats(output["boxes"]), floats(output["scores"]), output["labels"].tolist()
            keep = [
                i
                for i, (score, label) in enumerate(zip(scores, labels, strict=True))
                if label in wanted and score >= self.score
            ]
            results.append(
                ObjectDetection(
                    pred_boxes=[boxes[i] for i in keep],
                    scores=[scores[i] for i in keep],
                    labels=[self.categories[labels[i]] for i in keep],
                )
            )
        return results
