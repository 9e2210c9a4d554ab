"""Feature vectors from feature-store records: the paper's two representations, the authors' code variants, and
a scale-normalised one meant to carry over to people, distances and rooms not seen in training.

Features come from the store's raw detections and its `selected` indices (object, person, face), so a new
representation never needs a re-extraction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from handover_cli.errors import InputError
from handover_cli.schemas import FrameRecord
from handover_cli.vocab import COCO_KEYPOINT_NAMES, UPPER_BODY

# The paper's value for "no head pose" (no face, or no object in the frame).
ANGLE_SENTINEL = -999.0
ANGLES = ("yaw", "pitch", "roll")
KEYPOINTS = [COCO_KEYPOINT_NAMES[i] for i in UPPER_BODY]
# Keypoint R-CNN's keypoint scores are unbounded logits (visible joints ~2-15); sigmoid(score / 4) maps them
# to (0, 1) without saturating on the common range.
CONFIDENCE_SCALE = 4.0
L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = 5, 6, 7, 8, 9, 10


def object_box(record: FrameRecord) -> list[float] | None:
    detection = record.object_detection
    return None if detection.selected is None else detection.pred_boxes[detection.selected]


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


def has_object(record: FrameRecord) -> bool:
    return record.object_detection.selected is not None


def _points(record: FrameRecord) -> np.ndarray | None:
    keypoints = person_keypoints(record)
    return None if keypoints is None else np.asarray([keypoints[i][:2] for i in UPPER_BODY], dtype=np.float64)


def _paper(record: FrameRecord, relative: bool, corner: bool) -> list[float]:
    """The paper's features (`corner=False`) or the authors' code's (`corner=True`: top-left corner, x1 y1 x2 y2)."""
    n_object = 1 if relative else 4
    box = object_box(record)
    if box is None:
        return [0.0] * (n_object + 2 * len(UPPER_BODY)) + [ANGLE_SENTINEL] * 3
    x1, y1, x2, y2 = box
    reference = (x1, y1) if corner else ((x1 + x2) / 2, (y1 + y2) / 2)
    if relative:
        head = [1.0]
    elif corner:
        head = [x1, y1, x2, y2]
    else:
        head = [reference[0], reference[1], x2 - x1, y2 - y1]
    points = _points(record)
    if points is None:
        body = [0.0] * (2 * len(UPPER_BODY))
    else:
        body = (points - np.asarray(reference) if relative else points).ravel().tolist()
    angles = head_angles(record) or [ANGLE_SENTINEL] * 3
    return head + body + angles


def _paper_names(relative: bool, corner: bool) -> list[str]:
    if relative:
        head = ["object_present"]
        suffix = ("dx", "dy")
    else:
        head = (
            ["object_x1", "object_y1", "object_x2", "object_y2"]
            if corner
            else ["object_cx", "object_cy", "object_w", "object_h"]
        )
        suffix = ("x", "y")
    return head + [f"{name}_{axis}" for name in KEYPOINTS for axis in suffix] + list(ANGLES)


def _sigmoid(value: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, value))))


def _elbow_cosine(shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray) -> float:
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


NORMALISED_NAMES = (
    ["object_present", "person_present", "face_present", "object_w_scaled", "object_h_scaled"]
    + [f"{name}_{axis}_scaled" for name in KEYPOINTS for axis in ("dx", "dy")]
    + [f"{name}_confidence" for name in KEYPOINTS]
    + ["left_wrist_object_distance", "right_wrist_object_distance", "nearest_wrist_object_distance"]
    + ["left_elbow_cosine", "right_elbow_cosine", "left_arm_extension", "right_arm_extension"]
    + [f"{angle}_scaled" for angle in ANGLES]
)


def _normalised(record: FrameRecord) -> list[float]:
    """Scale-free features: lengths in shoulder widths, explicit presence flags instead of sentinels."""
    values = dict.fromkeys(NORMALISED_NAMES, 0.0)
    box = object_box(record)
    points = _points(record)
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
        values[f"{name}_confidence"] = _sigmoid(keypoints[index][2] / CONFIDENCE_SCALE)
    for side, shoulder, elbow, wrist in (
        ("left", L_SHOULDER, L_ELBOW, L_WRIST),
        ("right", R_SHOULDER, R_ELBOW, R_WRIST),
    ):
        values[f"{side}_elbow_cosine"] = _elbow_cosine(points[shoulder], points[elbow], points[wrist])
        values[f"{side}_arm_extension"] = float(np.linalg.norm(points[wrist] - points[shoulder])) / scale
    if box is not None:
        x1, y1, x2, y2 = box
        centre = np.asarray([(x1 + x2) / 2, (y1 + y2) / 2])
        values["object_w_scaled"] = (x2 - x1) / scale
        values["object_h_scaled"] = (y2 - y1) / scale
        for name, (dx, dy) in zip(KEYPOINTS, (points - centre) / scale, strict=True):
            values[f"{name}_dx_scaled"] = float(dx)
            values[f"{name}_dy_scaled"] = float(dy)
        distances = [float(np.linalg.norm(points[wrist] - centre)) / scale for wrist in (L_WRIST, R_WRIST)]
        values["left_wrist_object_distance"], values["right_wrist_object_distance"] = distances
        values["nearest_wrist_object_distance"] = min(distances)
    return list(values.values())


def _side_of_holding_arm(points: np.ndarray, centre: np.ndarray | None) -> int:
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


def _invariant(record: FrameRecord) -> list[float]:
    """Camera-invariant features: every length in shoulder widths (scale), every position relative to the body
    (translation), arms named holding/other and x and angles signed towards the holding side (mirror)."""
    values = dict.fromkeys(INVARIANT_NAMES, 0.0)
    box, points, angles = object_box(record), _points(record), head_angles(record)
    centre = None if box is None else np.asarray([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    values["object_present"] = float(box is not None)
    if points is None:
        return list(values.values())
    side = _side_of_holding_arm(points, centre)
    if angles is not None:
        yaw, pitch, roll = angles
        values.update(face_present=1.0, yaw_to_holding_side=side * yaw / 90, abs_yaw=abs(yaw) / 90)
        values.update(pitch_scaled=pitch / 90, roll_to_holding_side=side * roll / 90)
    keypoints = person_keypoints(record)
    detection = record.keypoint_detection
    person = detection.pred_boxes[detection.selected]
    scale = body_scale(points, person)
    confidences = [_sigmoid(keypoints[i][2] / CONFIDENCE_SCALE) for i in UPPER_BODY]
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
            "elbow_cosine": _elbow_cosine(points[shoulder], points[elbow], points[wrist]),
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
HOLDING_LEFT = list(range(11))
HOLDING_RIGHT = [0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9]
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


def _face_side(record: FrameRecord) -> float | None:
    """sqrt of the face box's area in pixels, or None without a face."""
    estimation = record.head_pose_estimation
    if estimation.selected is None:
        return None
    x1, y1, x2, y2 = estimation.predictions[estimation.selected].box
    return math.sqrt(max(1.0, (x2 - x1) * (y2 - y1)))


def _geometry(record: FrameRecord) -> list[float]:
    """Every distance between two of the 11 upper-body keypoints and the object centre, in shoulder widths, with
    the sizes of object and face: distances do not change when the person is farther away, off-centre, mirrored
    or the camera rolls; the few signed columns are signed towards the holding side."""
    values = dict.fromkeys(GEOMETRY_NAMES, 0.0)
    box, points, face = object_box(record), _points(record), _face_side(record)
    values.update(object_present=float(box is not None), face_present=float(face is not None))
    if points is None:
        return list(values.values())
    detection = record.keypoint_detection
    person = detection.pred_boxes[detection.selected]
    scale = body_scale(points, person)
    centre = None if box is None else np.asarray([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    side = _side_of_holding_arm(points, centre)
    middle = (points[L_SHOULDER] + points[R_SHOULDER]) / 2
    keypoints = person_keypoints(record)
    values.update(
        person_present=1.0,
        ear_distance=float(np.linalg.norm(points[3] - points[4])) / scale,
        nose_across=side * (points[0][0] - middle[0]) / scale,
        nose_height=(middle[1] - points[0][1]) / scale,
        person_score=float(detection.scores[detection.selected]) if detection.selected < len(detection.scores) else 0.0,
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
        objects = record.object_detection
        values.update(
            object_w=width / scale,
            object_h=height / scale,
            object_size=math.sqrt(width * height) / scale,
            object_elbow_dx=side * (centre[0] - points[elbow][0]) / scale,
            object_elbow_dy=(centre[1] - points[elbow][1]) / scale,
            object_in_torso=float(xs[0] <= centre[0] <= xs[1]),
            object_w_over_h=width / max(1.0, height),
            object_score=float(objects.scores[objects.selected]) if objects.selected < len(objects.scores) else 0.0,
        )
        if face is not None:
            values["object_over_face"] = math.sqrt(width * height) / face
    for a, b in PAIRS:
        if a in named and b in named:
            values[f"{a}_to_{b}"] = float(np.linalg.norm(named[a] - named[b])) / scale
    return list(values.values())


# What `--without MODULE` (catalog.MODULES) removes: the columns computed from that module's output. A column
# that combines two modules (keypoints relative to the object) goes with the object; the no-object rule is a
# switch of its own.
def feature_module(name: str) -> str:
    """The perception module whose output a column is computed from (one of MODULES)."""
    if name.endswith("confidence"):
        return "confidences"
    if name.startswith("face_") or name.split("_")[0] in ("yaw", "pitch", "roll", "abs"):
        return "head-pose"
    keypoint_to_object = any(name.startswith(f"{keypoint}_d") for keypoint in KEYPOINTS)
    return "object" if "object" in name or keypoint_to_object else "keypoints"


@dataclass(frozen=True)
class Representation:
    name: str
    names: list[str]
    compute: Callable[[FrameRecord], list[float]]
    camera_invariant: bool = False


def _paper_representation(name: str, relative: bool, corner: bool) -> Representation:
    return Representation(name, _paper_names(relative, corner), lambda r: _paper(r, relative, corner))


REPRESENTATIONS: dict[str, Representation] = {
    rep.name: rep
    for rep in [
        Representation("geometry", list(GEOMETRY_NAMES), _geometry, camera_invariant=True),
        Representation("invariant", list(INVARIANT_NAMES), _invariant, camera_invariant=True),
        _paper_representation("relative", relative=True, corner=False),
        _paper_representation("absolute", relative=False, corner=False),
        _paper_representation("relative-kwan2020", relative=True, corner=True),
        _paper_representation("absolute-kwan2020", relative=False, corner=True),
        Representation("normalised", list(NORMALISED_NAMES), _normalised),
    ]
}


def get_representation(name: str) -> Representation:
    if name not in REPRESENTATIONS:
        raise InputError(f"unknown representation {name!r}; choose from {', '.join(REPRESENTATIONS)}, all")
    return REPRESENTATIONS[name]


def feature_matrix(records: Sequence[FrameRecord], representation: str) -> tuple[np.ndarray, list[str]]:
    """float32 [n, d] features of `records` and the d column names."""
    rep = get_representation(representation)
    rows = [rep.compute(record) for record in records]
    with np.errstate(over="ignore"):  # an overflow is reported just below, naming the frame
        matrix = np.asarray(rows, dtype=np.float32).reshape(len(rows), len(rep.names))
    bad = np.argwhere(~np.isfinite(matrix))
    if len(bad):
        # Finite store values too large for float32 (or squared in a distance) overflow; never fit or predict on them.
        row, column = bad[0]
        raise InputError(
            f"frame {records[row].key}: feature {rep.names[column]} is not finite; its detections hold numbers too "
            "large to compute with, re-run `handover extract` on it"
        )
    return matrix, list(rep.names)


def object_mask(records: Sequence[FrameRecord]) -> np.ndarray:
    return np.fromiter((has_object(record) for record in records), dtype=bool, count=len(records))


def training_labels(records: Sequence[FrameRecord], no_object_rule: bool) -> np.ndarray:
    """Labels to fit: the stored labels, with no-object frames as negatives under the no-object rule."""
    labels = np.asarray([record.label for record in records], dtype=np.float32)
    if no_object_rule:
        labels[~object_mask(records)] = 0.0
    return labels


def apply_no_object_rule(probabilities: np.ndarray, records: Sequence[FrameRecord], no_object_rule: bool) -> np.ndarray:
    """Probability 0 wherever no object was detected (the paper's rule), when the rule is on."""
    if not no_object_rule:
        return probabilities
    return np.where(object_mask(records), probabilities, 0.0).astype(probabilities.dtype)
