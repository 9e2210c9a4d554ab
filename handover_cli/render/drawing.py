"""Overlays on RGB uint8 images: the selected object, person skeleton, face and head pose, and the decision.

Every `draw_*` function draws in place on a contiguous HxWx3 RGB array (colours below are RGB) and
returns it; `annotate_frame` draws everything a frame record holds onto a copy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from handover_cli.schemas import FrameRecord
from handover_cli.vocab import COCO_SKELETON

OBJECT_COLOUR = (255, 200, 0)
LIMB_COLOUR = (0, 255, 255)
JOINT_COLOUR = (255, 0, 255)
FACE_COLOUR = (255, 255, 255)
# Hopenet's draw_axis: x (pointing right) red, y (down) green, z (out of the face) blue.
AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
HANDOVER_COLOUR = (0, 170, 0)
NO_HANDOVER_COLOUR = (200, 0, 0)
ERROR_COLOUR = (110, 110, 110)
TEXT_COLOUR = (255, 255, 255)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def line_width(image: np.ndarray) -> int:
    """Lines about 1/250 of the shorter side, so overlays read the same at any resolution."""
    return max(1, round(min(image.shape[:2]) / 250))


def _point(x: float, y: float) -> tuple[int, int]:
    return round(x), round(y)


def _label(image: np.ndarray, text: str, x: float, y: float, background: tuple[int, int, int]) -> None:
    """Text on a filled strip whose bottom-left corner is (x, y), kept inside the image."""
    scale = max(0.4, min(image.shape[:2]) / 900)
    thickness = max(1, line_width(image) // 2)
    (width, height), baseline = cv2.getTextSize(text, FONT, scale, thickness)
    x = int(min(max(0, x), max(0, image.shape[1] - width)))
    y = int(max(height + baseline, y))
    cv2.rectangle(image, (x, y - height - baseline), (x + width, y), background, cv2.FILLED)
    cv2.putText(image, text, (x, y - baseline), FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)


def draw_object(image: np.ndarray, box: Sequence[float], label: str, score: float | None) -> np.ndarray:
    """The object box with "class score" on a strip above it."""
    x1, y1, x2, y2 = box
    cv2.rectangle(image, _point(x1, y1), _point(x2, y2), OBJECT_COLOUR, line_width(image))
    text = label if score is None else f"{label} {score:.2f}"
    _label(image, text, x1, y1 - line_width(image), OBJECT_COLOUR)
    return image


def draw_skeleton(image: np.ndarray, keypoints: Sequence[Sequence[float]]) -> np.ndarray:
    """The 17 COCO keypoints ([x, y, score] each), joined by the COCO limbs; every joint is drawn,
    confident or not, because the classifier uses every one."""
    width = line_width(image)
    for a, b in COCO_SKELETON:
        cv2.line(image, _point(*keypoints[a][:2]), _point(*keypoints[b][:2]), LIMB_COLOUR, width, cv2.LINE_AA)
    for x, y, _score in keypoints:
        cv2.circle(image, _point(x, y), width + 2, JOINT_COLOUR, cv2.FILLED)
    return image


def draw_face(image: np.ndarray, box: Sequence[float]) -> np.ndarray:
    x1, y1, x2, y2 = box
    cv2.rectangle(image, _point(x1, y1), _point(x2, y2), FACE_COLOUR, line_width(image))
    return image


def head_pose_axes(
    yaw: float, pitch: float, roll: float, centre: tuple[float, float], size: float
) -> list[tuple[float, float]]:
    """End points of the x, y, z axes of a head pose in degrees (Hopenet's draw_axis convention)."""
    pitch, yaw, roll = math.radians(pitch), -math.radians(yaw), math.radians(roll)
    cx, cy = centre
    x_axis = (
        cx + size * (math.cos(yaw) * math.cos(roll)),
        cy + size * (math.cos(pitch) * math.sin(roll) + math.cos(roll) * math.sin(pitch) * math.sin(yaw)),
    )
    y_axis = (
        cx + size * (-math.cos(yaw) * math.sin(roll)),
        cy + size * (math.cos(pitch) * math.cos(roll) - math.sin(pitch) * math.sin(yaw) * math.sin(roll)),
    )
    z_axis = (cx + size * math.sin(yaw), cy + size * (-math.cos(yaw) * math.sin(pitch)))
    return [x_axis, y_axis, z_axis]


def draw_head_pose(
    image: np.ndarray, yaw: float, pitch: float, roll: float, centre: tuple[float, float], size: float
) -> np.ndarray:
    """Head-pose axes from `centre`, each `size` pixels long when it lies in the image plane."""
    start = _point(*centre)
    width = line_width(image)
    for end, colour in zip(head_pose_axes(yaw, pitch, roll, centre, size), AXIS_COLOURS, strict=True):
        cv2.line(image, start, _point(*end), colour, width + 1, cv2.LINE_AA)
    return image


def draw_banner(image: np.ndarray, probability: float | None, decision: int | None, status: str = "ok") -> np.ndarray:
    """A strip across the top: green "HANDOVER p=…", red "no handover p=…", or grey with the frame's status."""
    if decision is None:
        text, colour = f"not classified: {status}", ERROR_COLOUR
    elif decision:
        text, colour = f"HANDOVER  p={probability:.2f}", HANDOVER_COLOUR
    else:
        text, colour = f"no handover  p={probability:.2f}", NO_HANDOVER_COLOUR
    scale = max(0.5, image.shape[0] / 600)
    thickness = max(1, line_width(image))
    (_, height), baseline = cv2.getTextSize(text, FONT, scale, thickness)
    strip = height + baseline + 2 * thickness + 4
    cv2.rectangle(image, (0, 0), (image.shape[1] - 1, strip), colour, cv2.FILLED)
    cv2.putText(image, text, (6, strip - baseline - thickness), FONT, scale, TEXT_COLOUR, thickness, cv2.LINE_AA)
    return image


def annotate_frame(
    image: np.ndarray, record: FrameRecord, probability: float | None, decision: int | None
) -> np.ndarray:
    """A copy of `image` with the record's selected object, person, face and head pose, and the decision."""
    canvas = np.ascontiguousarray(image, dtype=np.uint8).copy()
    people = record.keypoint_detection
    if people.selected is not None:
        draw_skeleton(canvas, people.pred_keypoints[people.selected])
    heads = record.head_pose_estimation
    if heads.selected is not None:
        head = heads.predictions[heads.selected]
        x1, y1, x2, y2 = head.box
        if x2 > x1 and y2 > y1:  # legacy poses without a box carry a zero box: no place to draw them
            draw_face(canvas, head.box)
            draw_head_pose(canvas, head.yaw, head.pitch, head.roll, ((x1 + x2) / 2, (y1 + y2) / 2), (y2 - y1) / 2)
    objects = record.object_detection
    if objects.selected is not None:
        i = objects.selected
        draw_object(canvas, objects.pred_boxes[i], objects.labels[i], objects.scores[i])
    return draw_banner(canvas, probability, decision, record.status)


def draw_status(image: np.ndarray, text: str) -> np.ndarray:
    """One line of text on a dark strip across the bottom (the live preview's fps and latency)."""
    scale = max(0.4, image.shape[0] / 900)
    thickness = max(1, line_width(image) // 2)
    (_, height), baseline = cv2.getTextSize(text, FONT, scale, thickness)
    top = image.shape[0] - height - baseline - 8
    cv2.rectangle(image, (0, top), (image.shape[1] - 1, image.shape[0] - 1), (0, 0, 0), cv2.FILLED)
    cv2.putText(image, text, (6, image.shape[0] - baseline - 4), FONT, scale, TEXT_COLOUR, thickness, cv2.LINE_AA)
    return image
