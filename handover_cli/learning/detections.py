"""What the feature representations read from a record: the selected object's box, person's keypoints and face,
and the body measures they share (shoulder-width scale, the holding arm, keypoint confidences)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from handover_cli.schemas import FrameRecord
from handover_cli.vocab import COCO_KEYPOINT_NAMES, UPPER_BODY

KEYPOINTS = [COCO_KEYPOINT_NAMES[i] for i in UPPER_BODY]
# Keypoint R-CNN's keypoint scores are unbounded logits (visible joints ~2-15); sigmoid(score / 4) maps them
# to (0, 1) without saturating on the common range.
CONFIDENCE_SCALE = 4.0
L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = 5, 6, 7, 8, 9, 10
# COCO keypoint order with left and right swapped (nose stays).
MIRRORED_KEYPOINTS = [0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15]


def object_box(record: FrameRecord) -> list[float] | None:
    detection = record.object_detection
    return None if detection.selected is None else detection.pred_boxes[detection.selected]


def box_centre(box: list[float] | None) -> np.ndarray | None:
    """[cx, cy] of an [x1, y1, x2, y2] box, or None without one."""
    return None if box is None else np.asarray([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])


def person_keypoints(record: FrameRecord) -> list[list[float]] | None:
    """The selected person's 17 [x, y, score] rows, or None."""
    detection = record.keypoint_detection
    if detection.selected is None or detection.selected >= len(detection.pred_keypoints):
        return None
    return detection.pred_keypoints[detection.selected]


def head_angles(record: FrameRecord) -> list[float] | None:
    estimation = record.head_pose_estimation
    if estimation.selected is None:
        return None
    pose = estimation.predictions[estimation.selected]
    return [pose.yaw, pose.pitch, pose.roll]


def selected_score(detection) -> float:
    """The detector's score of the selected detection (an object or a person); 0 where the store has none."""
    return float(detection.scores[detection.selected]) if detection.selected < len(detection.scores) else 0.0


def has_object(record: FrameRecord) -> bool:
    return record.object_detection.selected is not None


def upper_body_points(record: FrameRecord) -> np.ndarray | None:
    keypoints = person_keypoints(record)
    return None if keypoints is None else np.asarray([keypoints[i][:2] for i in UPPER_BODY], dtype=np.float64)


def sigmoid(value: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, value))))


def elbow_cosine(shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray) -> float:
    """cos of the elbow's angle: -1 for a straight arm, towards 1 for a folded one; 0 when degenerate."""
    upper, fore = shoulder - elbow, wrist - elbow
    norms = np.linalg.norm(upper) * np.linalg.norm(fore)
    return float(upper @ fore / norms) if norms > 1e-9 else 0.0


def body_scale(points: np.ndarray, person_box: Sequence[float]) -> float:
    """Shoulder width in pixels; a quarter of the person box's height when the shoulders coincide."""
    shoulders = float(np.linalg.norm(points[L_SHOULDER] - points[R_SHOULDER]))
    if shoulders >= 1.0:
        return shoulders
    return max(1.0, (person_box[3] - person_box[1]) / 4)


def side_of_holding_arm(points: np.ndarray, centre: np.ndarray | None) -> int:
    """+1 for the person's left arm, -1 for the right: the wrist nearer the object, else the more extended arm.
    Mirroring the scene swaps the arms and so the sign, which keeps every side-signed feature unchanged."""
    if centre is not None:
        left, right = (float(np.linalg.norm(points[wrist] - centre)) for wrist in (L_WRIST, R_WRIST))
        if left != right:
            return 1 if left < right else -1
    left, right = (
        float(np.linalg.norm(points[w] - points[s])) for s, w in ((L_SHOULDER, L_WRIST), (R_SHOULDER, R_WRIST))
    )
    return 1 if left >= right else -1


ARMS = {1: (L_SHOULDER, L_ELBOW, L_WRIST), -1: (R_SHOULDER, R_ELBOW, R_WRIST)}


def face_side(record: FrameRecord) -> float | None:
    """sqrt of the face box's area in pixels, or None without a face."""
    estimation = record.head_pose_estimation
    if estimation.selected is None:
        return None
    x1, y1, x2, y2 = estimation.predictions[estimation.selected].box
    return math.sqrt(max(1.0, (x2 - x1) * (y2 - y1)))
