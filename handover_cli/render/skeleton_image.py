"""The skeleton image of the paper's skeleton baseline: one frame's detections drawn on black.

What is drawn (in this order, later on top), for the *selected* detections only, in fixed RGB colours:
- the object box (OBJECT_COLOUR), a rectangle outline;
- the limbs of `vocab.COCO_SKELETON`: a limb between two left-side keypoints in LEFT_COLOUR, two
  right-side keypoints in RIGHT_COLOUR, any other (nose, shoulder-to-shoulder, hip-to-hip) in CENTRE_COLOUR;
- the 17 keypoints as filled discs (KEYPOINT_COLOUR);
- the head-orientation arrow (HEAD_COLOUR) from the face box's centre: the direction the face points,
  projected into the image as Hopenet's `draw_axis` draws its z axis: dx = -sin(yaw), dy = -cos(yaw) sin(pitch),
  times HEAD_ARROW_FRACTION of the image size. A face looking straight at the camera has no arrow to draw: it
  gets a HEAD_COLOUR disc instead, so the image still says that a face was found.

Coordinates are scaled from the record's width x height to the output size, per axis (the whole frame maps onto
the whole image). Drawing is aliased (cv2.LINE_8) so every drawn pixel has exactly one of the colours above.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from handover_cli.config import SKELETON_SIZE
from handover_cli.errors import InputError
from handover_cli.schemas import FrameRecord
from handover_cli.vocab import COCO_KEYPOINT_NAMES, COCO_SKELETON

OBJECT_COLOUR = (0, 255, 0)
LEFT_COLOUR = (0, 128, 255)
RIGHT_COLOUR = (255, 128, 0)
CENTRE_COLOUR = (255, 255, 0)
KEYPOINT_COLOUR = (255, 255, 255)
HEAD_COLOUR = (255, 0, 0)
HEAD_ARROW_FRACTION = 0.25
# Line thickness and keypoint radius for a 224-pixel image; they scale with the image size.
LINE_WIDTH_224 = 2
KEYPOINT_RADIUS_224 = 3


def _side(index: int) -> str:
    name = COCO_KEYPOINT_NAMES[index]
    return name.split("_", 1)[0] if "_" in name else "centre"


def limb_colour(a: int, b: int) -> tuple[int, int, int]:
    sides = {_side(a), _side(b)}
    if sides == {"left"}:
        return LEFT_COLOUR
    if sides == {"right"}:
        return RIGHT_COLOUR
    return CENTRE_COLOUR


def head_direction(yaw: float, pitch: float) -> tuple[float, float]:
    """Unit-length-at-most image direction (dx, dy) the face points to, from Hopenet angles in degrees."""
    yaw_rad, pitch_rad = math.radians(yaw), math.radians(pitch)
    return -math.sin(yaw_rad), -math.cos(yaw_rad) * math.sin(pitch_rad)


def source_size_of(record: FrameRecord, source_size: tuple[int, int] | None = None) -> tuple[int, int]:
    """(width, height) of the frame the record's pixels refer to; `source_size` fills in for legacy records."""
    if record.width and record.height:
        return record.width, record.height
    if source_size is not None:
        return source_size
    raise InputError(
        f"frame {record.key}: the record has no width/height (legacy store); "
        "give the frames' size (render-skeleton --source-size WxH, or extra['source_size'] = [W, H])"
    )


def render_skeleton(
    record: FrameRecord, size: int = SKELETON_SIZE, source_size: tuple[int, int] | None = None
) -> np.ndarray:
    """The record's skeleton image: an RGB uint8 array of shape (size, size, 3)."""
    width, height = source_size_of(record, source_size)
    sx, sy = size / width, size / height
    line = max(1, round(LINE_WIDTH_224 * size / 224))
    radius = max(1, round(KEYPOINT_RADIUS_224 * size / 224))
    image = np.zeros((size, size, 3), np.uint8)

    def point(x: float, y: float) -> tuple[int, int]:
        return round(x * sx), round(y * sy)

    objects = record.object_detection
    if objects.selected is not None:
        x1, y1, x2, y2 = objects.pred_boxes[objects.selected]
        cv2.rectangle(image, point(x1, y1), point(x2, y2), OBJECT_COLOUR, line, cv2.LINE_8)

    people = record.keypoint_detection
    if people.selected is not None and people.selected < len(people.pred_keypoints):
        keypoints = [point(x, y) for x, y, _score in people.pred_keypoints[people.selected]]
        for a, b in COCO_SKELETON:
            cv2.line(image, keypoints[a], keypoints[b], limb_colour(a, b), line, cv2.LINE_8)
        for centre in keypoints:
            cv2.circle(image, centre, radius, KEYPOINT_COLOUR, -1, cv2.LINE_8)

    faces = record.head_pose_estimation
    if faces.selected is not None:
        face = faces.predictions[faces.selected]
        x1, y1, x2, y2 = face.box
        start = point((x1 + x2) / 2, (y1 + y2) / 2)
        dx, dy = head_direction(face.yaw, face.pitch)
        length = HEAD_ARROW_FRACTION * size
        end = (round(start[0] + dx * length), round(start[1] + dy * length))
        if end == start:
            cv2.circle(image, start, radius, HEAD_COLOUR, -1, cv2.LINE_8)
        else:
            cv2.arrowedLine(image, start, end, HEAD_COLOUR, line, cv2.LINE_8, tipLength=0.3)
    return image
