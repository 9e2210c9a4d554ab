"""`--profile realtime`'s and `yolo`'s head pose: yaw, pitch and roll read off each person's five face keypoints
(nose, eyes, ears, COCO 0-4) instead of MTCNN + Hopenet, so it costs nothing beside the keypoint model.

The geometry, in image coordinates (degrees; the signs follow the picture, not a calibration against Hopenet):
roll is the tilt of the line from the right eye to the left; yaw is where the nose sits between the ears (or,
with one ear hidden, between the eyes), 0 when midway; pitch is how far the nose sits below the eye line, against
a frontal face's, in units of the eye distance. A person whose nose and both eyes are not all visible with
probability >= `face_prob` has no face. The face box spans the five points, grown by half the eye distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from handover_cli.schemas import HeadPose, KeypointDetection, ModelInfo

NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR = range(5)
# A frontal face's nose sits about this many eye distances below the eyes' line.
FRONTAL_NOSE_DROP = 0.6
MAX_ANGLE = 90.0


def _probability(logit: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, logit))))


def _asin_degrees(value: float) -> float:
    return math.degrees(math.asin(max(-1.0, min(1.0, value))))


def head_angles(points: Sequence[Sequence[float]], face_prob: float) -> tuple[float, float, float, float] | None:
    """(yaw, pitch, roll, score) of one person's 17 [x, y, logit] keypoints, or None without a visible face."""
    visible = [_probability(point[2]) >= face_prob for point in points[:5]]
    if not (visible[NOSE] and visible[LEFT_EYE] and visible[RIGHT_EYE]):
        return None
    nose, left_eye, right_eye = (np.asarray(points[i][:2], dtype=float) for i in (NOSE, LEFT_EYE, RIGHT_EYE))
    across = left_eye - right_eye
    eye_distance = float(np.hypot(*across))
    if eye_distance < 1e-6:
        return None
    roll = math.degrees(math.atan2(across[1], across[0]))
    if visible[LEFT_EAR] and visible[RIGHT_EAR]:
        left, right = points[LEFT_EAR][0], points[RIGHT_EAR][0]
    else:
        left, right = left_eye[0], right_eye[0]
    span = left - right
    yaw = 0.0 if abs(span) < 1e-6 else _asin_degrees(2 * (nose[0] - right) / span - 1)
    # The nose's drop below the eye line, measured across it (so roll does not count as pitch).
    normal = np.array([-across[1], across[0]]) / eye_distance
    drop = float(np.dot(nose - (left_eye + right_eye) / 2, normal)) / eye_distance
    pitch = max(-MAX_ANGLE, min(MAX_ANGLE, math.degrees(math.atan2(FRONTAL_NOSE_DROP - drop, FRONTAL_NOSE_DROP))))
    score = min(_probability(points[i][2]) for i in (NOSE, LEFT_EYE, RIGHT_EYE))
    return yaw, pitch, roll, score


def face_box(points: Sequence[Sequence[float]], eye_distance: float) -> list[float]:
    xs = [point[0] for point in points[:5]]
    ys = [point[1] for point in points[:5]]
    margin = eye_distance / 2
    return [min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin]


class KeypointHeadPose:
    """Head pose from the keypoint module's results (`reads_keypoints`): one face per person with a visible face."""

    role = "headpose"
    reads_keypoints = True

    def __init__(self, face_prob: float = 0.5):
        self.face_prob = float(face_prob)

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role="headpose", name="keypoint-geometry", weights="none")]

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device: torch.device, precision: str) -> None:
        """Nothing to load: the angles are geometry."""

    def from_keypoints(self, people: list[KeypointDetection]) -> list[list[HeadPose]]:
        faces = []
        for detection in people:
            found = []
            for points in detection.pred_keypoints:
                angles = head_angles(points, self.face_prob)
                if angles is None:
                    continue
                yaw, pitch, roll, score = angles
                eyes = np.subtract(points[LEFT_EYE][:2], points[RIGHT_EYE][:2])
                box = face_box(points, float(np.hypot(*eyes)))
                found.append(HeadPose(yaw=yaw, pitch=pitch, roll=roll, box=box, score=score))
            faces.append(found)
        return faces

    def __call__(self, images: list[np.ndarray]) -> list[list[HeadPose]]:
        raise TypeError("KeypointHeadPose reads the keypoint module's results: call from_keypoints(people)")
