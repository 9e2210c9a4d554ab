"""The representations of ours, scale-free and built to carry over to people, distances and rooms not seen in
training: `normalised` (left and right as filmed), `invariant` and `geometry` (also mirror-free)."""

from __future__ import annotations

import math

import numpy as np

from handover_cli.learning.detections import (
    ARMS,
    CONFIDENCE_SCALE,
    KEYPOINTS,
    L_ELBOW,
    L_SHOULDER,
    L_WRIST,
    MIRRORED_KEYPOINTS,
    R_ELBOW,
    R_SHOULDER,
    R_WRIST,
    body_scale,
    box_centre,
    elbow_cosine,
    face_side,
    head_angles,
    object_box,
    person_keypoints,
    selected_score,
    side_of_holding_arm,
    sigmoid,
    upper_body_points,
)
from handover_cli.schemas import FrameRecord
from handover_cli.vocab import UPPER_BODY

ANGLES = ("yaw", "pitch", "roll")


NORMALISED_NAMES = (
    ["object_present", "person_present", "face_present", "object_w_scaled", "object_h_scaled"]
    + [f"{name}_{axis}_scaled" for name in KEYPOINTS for axis in ("dx", "dy")]
    + [f"{name}_confidence" for name in KEYPOINTS]
    + ["left_wrist_object_distance", "right_wrist_object_distance", "nearest_wrist_object_distance"]
    + ["left_elbow_cosine", "right_elbow_cosine", "left_arm_extension", "right_arm_extension"]
    + [f"{angle}_scaled" for angle in ANGLES]
)


def normalised(record: FrameRecord) -> list[float]:
    """Scale-free features: lengths in shoulder widths, explicit presence flags instead of sentinels."""
    values = dict.fromkeys(NORMALISED_NAMES, 0.0)
    box = object_box(record)
    points = upper_body_points(record)
    angles = head_angles(record)
    if box is not None:
        values["object_present"] = 1.0
    if angles is not None:
        values["face_present"] = 1.0
        for angle, value in zip(ANGLES, angles, strict=True):
            values[f"{angle}_scaled"] = value / 90.0
    if points is None:
        return list(values.values())
    keypoints = person_keypoints(record)
    detection = record.keypoint_detection
    scale = body_scale(points, detection.pred_boxes[detection.selected])
    values["person_present"] = 1.0
    for index, name in zip(UPPER_BODY, KEYPOINTS, strict=True):
        values[f"{name}_confidence"] = sigmoid(keypoints[index][2] / CONFIDENCE_SCALE)
    for side, shoulder, elbow, wrist in (
        ("left", L_SHOULDER, L_ELBOW, L_WRIST),
        ("right", R_SHOULDER, R_ELBOW, R_WRIST),
    ):
        values[f"{side}_elbow_cosine"] = elbow_cosine(points[shoulder], points[elbow], points[wrist])
        values[f"{side}_arm_extension"] = float(np.linalg.norm(points[wrist] - points[shoulder])) / scale
    if box is not None:
        x1, y1, x2, y2 = box
        centre = box_centre(box)
        values["object_w_scaled"] = (x2 - x1) / scale
        values["object_h_scaled"] = (y2 - y1) / scale
        for name, (dx, dy) in zip(KEYPOINTS, (points - centre) / scale, strict=True):
            values[f"{name}_dx_scaled"] = float(dx)
            values[f"{name}_dy_scaled"] = float(dy)
        distances = [float(np.linalg.norm(points[wrist] - centre)) / scale for wrist in (L_WRIST, R_WRIST)]
        values["left_wrist_object_distance"], values["right_wrist_object_distance"] = distances
        values["nearest_wrist_object_distance"] = min(distances)
    return list(values.values())


ARM_FEATURES = (
    "upper_arm", "forearm", "extension", "extension_ratio", "elbow_cosine", "wrist_object_distance",
    "wrist_dx", "wrist_dy", "elbow_dy", "wrist_confidence", "elbow_confidence",
)  # fmt: skip
INVARIANT_NAMES = (
    ["object_present", "person_present", "face_present", "object_w", "object_h", "object_size"]
    + ["object_dx", "object_dy", "object_dy_nose", "shoulder_over_height", "shoulder_over_width", "eye_distance"]
    + [f"{arm}_{name}" for arm in ("holding", "other") for name in ARM_FEATURES]
    + ["mean_confidence", "yaw_to_holding_side", "abs_yaw", "pitch_scaled", "roll_to_holding_side"]
)


def invariant(record: FrameRecord) -> list[float]:
    """Camera-invariant features: every length in shoulder widths (scale), every position relative to the body
    (translation), arms named holding/other and x and angles signed towards the holding side (mirror)."""
    values = dict.fromkeys(INVARIANT_NAMES, 0.0)
    box, points, angles = object_box(record), upper_body_points(record), head_angles(record)
    centre = box_centre(box)
    values["object_present"] = float(box is not None)
    if points is None:
        return list(values.values())
    side = side_of_holding_arm(points, centre)
    if angles is not None:
        yaw, pitch, roll = angles
        values.update(face_present=1.0, yaw_to_holding_side=side * yaw / 90, abs_yaw=abs(yaw) / 90)
        values.update(pitch_scaled=pitch / 90, roll_to_holding_side=side * roll / 90)
    keypoints = person_keypoints(record)
    detection = record.keypoint_detection
    person = detection.pred_boxes[detection.selected]
    scale = body_scale(points, person)
    confidences = [sigmoid(keypoints[i][2] / CONFIDENCE_SCALE) for i in UPPER_BODY]
    middle = (points[L_SHOULDER] + points[R_SHOULDER]) / 2
    values.update(
        person_present=1.0,
        shoulder_over_height=scale / max(1.0, person[3] - person[1]),
        shoulder_over_width=scale / max(1.0, person[2] - person[0]),
        eye_distance=float(np.linalg.norm(points[1] - points[2])) / scale,
        mean_confidence=float(np.mean(confidences)),
    )
    if centre is not None:
        width, height = box[2] - box[0], box[3] - box[1]
        values.update(object_w=width / scale, object_h=height / scale, object_size=math.sqrt(width * height) / scale)
        values.update(
            object_dx=side * (centre[0] - middle[0]) / scale,
            object_dy=(centre[1] - middle[1]) / scale,
            object_dy_nose=(centre[1] - points[0][1]) / scale,
        )
    for arm, arm_side in (("holding", side), ("other", -side)):
        shoulder, elbow, wrist = ARMS[arm_side]
        upper = float(np.linalg.norm(points[elbow] - points[shoulder]))
        fore = float(np.linalg.norm(points[wrist] - points[elbow]))
        reach = float(np.linalg.norm(points[wrist] - points[shoulder]))
        arm_values = {
            "upper_arm": upper / scale,
            "forearm": fore / scale,
            "extension": reach / scale,
            "extension_ratio": reach / (upper + fore) if upper + fore > 1e-9 else 0.0,
            "elbow_cosine": elbow_cosine(points[shoulder], points[elbow], points[wrist]),
            "wrist_object_distance": 0.0 if centre is None else float(np.linalg.norm(points[wrist] - centre)) / scale,
            "wrist_dx": side * (points[wrist][0] - points[shoulder][0]) / scale,
            "wrist_dy": (points[wrist][1] - points[shoulder][1]) / scale,
            "elbow_dy": (points[elbow][1] - points[shoulder][1]) / scale,
            "wrist_confidence": confidences[wrist],
            "elbow_confidence": confidences[elbow],
        }
        values.update({f"{arm}_{name}": value for name, value in arm_values.items()})
    return list(values.values())


# The 11 upper-body keypoints named by arm (holding/other instead of left/right, so that a mirrored scene gives
# the same columns), then the object; HOLDING_LEFT/HOLDING_RIGHT index the keypoints in that order.
POINTS = ["nose"] + [
    f"{arm}_{part}" for part in ("eye", "ear", "shoulder", "elbow", "wrist") for arm in ("holding", "other")
]
POINTS.append("object")
HOLDING_LEFT = list(range(len(UPPER_BODY)))
HOLDING_RIGHT = MIRRORED_KEYPOINTS[: len(UPPER_BODY)]
PAIRS = [(a, b) for i, a in enumerate(POINTS) for b in POINTS[i + 1 :]]
GEOMETRY_NAMES = (
    ["object_present", "person_present", "face_present", "object_w", "object_h", "object_size"]
    + [f"{a}_to_{b}" for a, b in PAIRS]
    + [
        "face_size",
        "object_over_face",
        "ear_distance",
        "nose_across",
        "nose_height",
        "object_elbow_dx",
        "object_elbow_dy",
    ]
    + ["object_in_torso", "object_w_over_h", "object_score", "person_score", "mean_raw_confidence"]
)


def geometry(record: FrameRecord) -> list[float]:
    """Every distance between two of the 11 upper-body keypoints and the object centre, in shoulder widths, with
    the sizes of object and face: distances do not change when the person is farther away, off-centre, mirrored
    or the camera rolls; the few signed columns are signed towards the holding side."""
    values = dict.fromkeys(GEOMETRY_NAMES, 0.0)
    box, points, face = object_box(record), upper_body_points(record), face_side(record)
    values.update(object_present=float(box is not None), face_present=float(face is not None))
    if points is None:
        return list(values.values())
    detection = record.keypoint_detection
    person = detection.pred_boxes[detection.selected]
    scale = body_scale(points, person)
    centre = box_centre(box)
    side = side_of_holding_arm(points, centre)
    middle = (points[L_SHOULDER] + points[R_SHOULDER]) / 2
    keypoints = person_keypoints(record)
    values.update(
        person_present=1.0,
        ear_distance=float(np.linalg.norm(points[3] - points[4])) / scale,
        nose_across=side * (points[0][0] - middle[0]) / scale,
        nose_height=(middle[1] - points[0][1]) / scale,
        person_score=selected_score(detection),
        mean_raw_confidence=float(np.mean([keypoints[i][2] for i in UPPER_BODY])),
    )
    if face is not None:
        values["face_size"] = face / scale
    order = HOLDING_LEFT if side == 1 else HOLDING_RIGHT
    named = dict(zip(POINTS, points[order], strict=False))
    if centre is not None:
        named["object"] = centre
        width, height = box[2] - box[0], box[3] - box[1]
        _, elbow, _ = ARMS[side]
        xs = sorted((points[L_SHOULDER][0], points[R_SHOULDER][0]))
        values.update(
            object_w=width / scale,
            object_h=height / scale,
            object_size=math.sqrt(width * height) / scale,
            object_elbow_dx=side * (centre[0] - points[elbow][0]) / scale,
            object_elbow_dy=(centre[1] - points[elbow][1]) / scale,
            object_in_torso=float(xs[0] <= centre[0] <= xs[1]),
            object_w_over_h=width / max(1.0, height),
            object_score=selected_score(record.object_detection),
        )
        if face is not None:
            values["object_over_face"] = math.sqrt(width * height) / face
    for a, b in PAIRS:
        if a in named and b in named:
            values[f"{a}_to_{b}"] = float(np.linalg.norm(named[a] - named[b])) / scale
    return list(values.values())
