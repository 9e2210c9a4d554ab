"""The extras a representation can take (`-r relative+reach`, `-r geometry+reach+hands`): columns read from the
fields only `--profile realtime` stores hold, appended after the base representation's.

- `reach`: from `keypoint_detection.world_keypoints` (BlazePose's world landmarks, hip-centred metres, +z away
  from the camera), how far each wrist is in front of its shoulder: the reach towards the camera that a 2-D
  store cannot see.
- `hands`: how open each hand is, from MediaPipe Hands' 21 landmarks (`keypoint_detection.hands`, `extract
  --hands`), and how far BlazePose's own hand points (`keypoint_detection.hand_points`) spread from the wrist.

Every value is a finite float within the bounds below; what is missing is 0 with its presence flag 0.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from handover_cli.learning.detections import L_ELBOW, L_SHOULDER, L_WRIST, R_ELBOW, R_SHOULDER, R_WRIST
from handover_cli.schemas import FrameRecord

SIDES = {"left": (L_SHOULDER, L_ELBOW, L_WRIST), "right": (R_SHOULDER, R_ELBOW, R_WRIST)}
# Bounds: an arm is under a metre long, so a wrist is never this far in front of or behind its shoulder; a flat
# open hand's fingertips are about twice the palm's length from the wrist and BlazePose's hand points within a
# forearm of it, so the limits only catch damaged stores.
FORWARD_LIMIT_M = 1.5
OPENNESS_LIMIT = 4.0
SPREAD_LIMIT = 2.0
# MediaPipe Hands' landmark indices: the wrist, the middle finger's knuckle (the palm's length) and the fingertips.
WRIST, MIDDLE_KNUCKLE, FINGERTIPS = 0, 9, (4, 8, 12, 16, 20)
# A length under this is degenerate (a point on top of another): its ratio is 0.
TINY_M, TINY_PX = 1e-6, 1.0


@dataclass(frozen=True)
class Extra:
    name: str
    names: tuple[str, ...]
    compute: Callable[[FrameRecord], list[float]]
    field: str  # the keypoint_detection field it reads; a store none of whose frames has it is refused


def _selected(record: FrameRecord, field: str) -> list | None:
    """The selected person's entry of a per-person field (`world_keypoints`, `hand_points`), or None."""
    detection = record.keypoint_detection
    rows = getattr(detection, field)
    return None if detection.selected is None or detection.selected >= len(rows) else rows[detection.selected]


def _clip(value: float, limit: float) -> float:
    return float(min(max(value, -limit), limit))


REACH_NAMES = (
    "world_present",
    "left_wrist_forward",
    "right_wrist_forward",
    "left_wrist_forward_ratio",
    "right_wrist_forward_ratio",
    "wrist_forward_ratio_max",
)


def reach(record: FrameRecord) -> list[float]:
    """`{side}_wrist_forward`: the shoulder's z minus the wrist's, metres in [-1.5, 1.5] (> 0: the wrist is nearer
    the camera); `_ratio`: that over the arm's length (upper arm + forearm), in [-1, 1]; `wrist_forward_ratio_max`
    the larger of the two (the arm reaching most, either side)."""
    world = _selected(record, "world_keypoints")
    if world is None:
        return [0.0] * len(REACH_NAMES)
    points = np.asarray(world, dtype=np.float64)
    forward, ratios = [], []
    for shoulder, elbow, wrist in SIDES.values():
        ahead = points[shoulder][2] - points[wrist][2]
        length = np.linalg.norm(points[elbow] - points[shoulder]) + np.linalg.norm(points[wrist] - points[elbow])
        forward.append(_clip(ahead, FORWARD_LIMIT_M))
        # |z difference| <= the wrist's distance from the shoulder <= the arm's length, so the ratio is in [-1, 1]
        ratios.append(_clip(ahead / length, 1.0) if np.isfinite(length) and length > TINY_M else 0.0)
    return [1.0, *forward, *ratios, max(ratios)]


HANDS_NAMES = (
    "hand_points_present",
    "left_hand_spread",
    "right_hand_spread",
    "left_hand_found",
    "right_hand_found",
    "left_hand_openness",
    "right_hand_openness",
)


def _spread(points: Sequence[Sequence[float]], keypoints: Sequence[Sequence[float]], elbow: int, wrist: int) -> float:
    """BlazePose's pinky, index and thumb's mean distance from its wrist (`points`: wrist first), in forearms, in
    [0, 2]; 0 where the forearm is degenerate."""
    hand = np.asarray([point[:2] for point in points], dtype=np.float64)
    forearm = np.linalg.norm(np.subtract(keypoints[wrist][:2], keypoints[elbow][:2]))
    if not np.isfinite(forearm) or forearm < TINY_PX:
        return 0.0
    return _clip(float(np.mean(np.linalg.norm(hand[1:] - hand[0], axis=1)) / forearm), SPREAD_LIMIT)


def openness(landmarks: Sequence[Sequence[float]]) -> float:
    """The five fingertips' mean distance from the wrist over the palm's length (wrist to the middle knuckle), in
    [0, 4]: about 2 for a flat open hand, 1 or less for a fist; 0 where the palm is degenerate."""
    points = np.asarray(landmarks, dtype=np.float64)
    palm = np.linalg.norm(points[MIDDLE_KNUCKLE] - points[WRIST])
    if not np.isfinite(palm) or palm < TINY_PX:
        return 0.0
    tips = np.linalg.norm(points[list(FINGERTIPS)] - points[WRIST], axis=1)
    return _clip(float(np.mean(tips) / palm), OPENNESS_LIMIT) if np.isfinite(tips).all() else 0.0


def hands(record: FrameRecord) -> list[float]:
    """BlazePose's hand spread of the selected person (`hand_points_present`: they are stored) and, per side,
    the most confident 21-landmark hand of that side in the image (`_found`) and its openness."""
    values = dict.fromkeys(HANDS_NAMES, 0.0)
    points = _selected(record, "hand_points")
    keypoints = record.keypoint_detection.pred_keypoints
    if points is not None:
        person = keypoints[record.keypoint_detection.selected]
        values["hand_points_present"] = 1.0
        for index, (side, (_, elbow, wrist)) in enumerate(SIDES.items()):
            values[f"{side}_hand_spread"] = _spread(points[4 * index : 4 * index + 4], person, elbow, wrist)
    for side in SIDES:
        found = [hand for hand in record.keypoint_detection.hands if hand.side == side]
        if found:
            best = max(found, key=lambda hand: hand.score)
            values[f"{side}_hand_found"] = 1.0
            values[f"{side}_hand_openness"] = openness(best.landmarks)
    return list(values.values())


EXTRAS: dict[str, Extra] = {
    "reach": Extra("reach", REACH_NAMES, reach, "world_keypoints"),
    "hands": Extra("hands", HANDS_NAMES, hands, "hand_points"),
}
