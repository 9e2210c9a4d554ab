"""Body keypoints: torchvision Keypoint R-CNN (COCO), all 17 keypoints of every confident person."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from handover_cli.config import PERSON_SCORE
from handover_cli.perception import weights
from handover_cli.perception.accel import prepare
from handover_cli.perception.base import NotLoadedError, floats, image_tensors, inference, require_weights, score_floor
from handover_cli.schemas import KeypointDetection, ModelInfo

PERSON_LABEL = 1


class KeypointDetector:
    """Keypoint R-CNN; every person with score >= `score`, keypoints as [x, y, heatmap score] in COCO order."""

    role = "keypoints"

    def __init__(self, score: float = PERSON_SCORE, min_size: int | None = None, max_size: int | None = None):
        self.spec = weights.SPECS["keypointrcnn_resnet50_fpn"]
        self.score = float(score)
        self.sizes = {k: v for k, v in (("min_size", min_size), ("max_size", max_size)) if v is not None}
        self.model: nn.Module | None = None

    def models(self) -> list[ModelInfo]:
        return [
            ModelInfo(
                role="keypoints", name=self.spec.name, weights=self.spec.weights.name, weights_file=self.spec.file_name
            )
        ]

    def missing_weights(self) -> list[str]:
        return self.spec.missing_lines()

    def load(self, device: torch.device, precision: str) -> None:
        require_weights(self)
        state = weights.load_torchvision_state(self.spec)
        # The user's threshold as box_score_thresh yields the same people >= threshold as filtering afterwards
        # (NMS only suppresses a box for a higher-scoring one, top-100 keeps the highest), and the costly
        # keypoint head then runs on the confident people only.
        model = self.spec.build(box_score_thresh=score_floor(self.score), **self.sizes)
        weights.load_strict(model, state, self.spec.path(), self.spec.name)
        self.attach(model, device, precision)

    def attach(self, model: nn.Module, device: torch.device, precision: str) -> None:
        """Use an already built torchvision-style keypoint model (also how tests plug in fakes)."""
        heads = [
            model.rpn.head.cls_logits,
            model.rpn.head.bbox_pred,
            model.roi_heads.box_predictor,
            model.roi_heads.keypoint_predictor,
        ]
        self.model = prepare(model, device, precision, heads)
        self.device, self.precision = device, precision

    def __call__(self, images: list[np.ndarray]) -> list[KeypointDetection]:
        if self.model is None:
            raise NotLoadedError("KeypointDetector.load() must be called first")
        if not images:
            return []
        with inference(self.device, self.precision):
            outputs = self.model(image_tensors(images, self.device))
        results = []
        for output in outputs:
            boxes, scores, labels = floats(output["boxes"]), floats(output["scores"]), output["labels"].tolist()
            points, point_scores = floats(output["keypoints"]), floats(output["keypoints_scores"])
            keep = [
                i
                for i, (score, label) in enumerate(zip(scores, labels, strict=True))
                if label == PERSON_LABEL and score >= self.score
            ]
            results.append(
                KeypointDetection(
                    pred_boxes=[boxes[i] for i in keep],
                    scores=[scores[i] for i in keep],
                    pred_keypoints=[
                        [[x, y, s] for (x, y, _visible), s in zip(points[i], point_scores[i], strict=True)]
                        for i in keep
                    ],
                )
            )
        return results
