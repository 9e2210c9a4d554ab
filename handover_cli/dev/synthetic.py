"""Synthetic feature stores with a learnable rule, for tests, benchmarks and the demo.

The rule: a frame is a handover when the person's arm is extended *and* the object is in that hand. Negatives
are the object held close to the body, and the object on a table with the arm relaxed or extended (pointing).
Each video is one person in one room: its own body size (distance to the camera), position, handing side,
head-pose habit, object size and table height; frames within a video drift slowly, like real near-duplicate
frames. So a classifier that has seen other frames of a video (by-frame splits) has it easier than one that
meets a new video (by-video splits), and raw-pixel features generalise worse than scale-normalised ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handover_cli.io.store import atomic_write_json
from handover_cli.schemas import FeatureStore, FrameRecord, StoreMeta
from handover_cli.selection import largest_index, select_face

WIDTH, HEIGHT = 640, 480
FRAME_STEP = 5
FPS = 25.0
OBJECT_CLASS = "apple"

# Body layout in shoulder widths, relative to the neck (midpoint of the shoulders), for a person facing the
# camera: nose, left eye, right eye, left ear, right ear, then hips, knees, ankles (left, right).
HEAD = [(0.0, -0.9), (0.15, -1.0), (-0.15, -1.0), (0.35, -0.95), (-0.35, -0.95)]
LEGS = [(0.4, 1.6), (-0.4, 1.6), (0.4, 2.4), (-0.4, 2.4), (0.4, 3.2), (-0.4, 3.2)]
UPPER_ARM, FOREARM = 0.8, 0.75


def _arm(
    shoulder: np.ndarray, side: float, extension: float, scale: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and wrist (pixels) of one arm: `extension` 0 holds the hand at the waist, 1 stretches it out."""
    droop = np.deg2rad(rng.uniform(15, 45))
    relaxed_elbow = UPPER_ARM * np.array([side * 0.15, 0.98])
    relaxed_wrist = relaxed_elbow + FOREARM * np.array([-side * 0.85, -0.5])
    reach = np.array([side * np.cos(droop), np.sin(droop)])
    elbow = (1 - extension) * relaxed_elbow + extension * UPPER_ARM * reach
    wrist = (1 - extension) * relaxed_wrist + extension * (UPPER_ARM + FOREARM) * reach
    return shoulder + scale * elbow, shoulder + scale * wrist


def _skeleton(neck: np.ndarray, side: float, extension: float, scale: float, rng: np.random.Generator) -> np.ndarray:
    """The 17 COCO joints (pixels, jittered) of a person facing the camera, the arm on `side` reaching out
    by `extension`, the other relaxed."""
    joints = np.zeros((17, 2))
    joints[:5] = neck + scale * np.array(HEAD)
    shoulders = [neck + scale * np.array([0.5 * side, 0.0]), neck + scale * np.array([-0.5 * side, 0.0])]
    elbow, wrist = _arm(shoulders[0], side, extension, scale, rng)
    other_elbow, other_wrist = _arm(shoulders[1], -side, 0.0, scale, rng)
    handing = {5: shoulders[0], 7: elbow, 9: wrist}
    other = {6: shoulders[1], 8: other_elbow, 10: other_wrist}
    if side < 0:  # the person hands with their right arm: swap the COCO left/right indices
        handing, other = ({k + 1: v for k, v in handing.items()}, {k - 1: v for k, v in other.items()})
    for joint, point in {**handing, **other}.items():
        joints[joint] = point
    joints[11:] = neck + scale * np.array(LEGS)
    return joints + rng.normal(0, 0.03 * scale, joints.shape)


def _video(index: int, n_frames: int, seed: int, rates: dict[str, float], labelled: bool) -> list[dict]:
    rng = np.random.default_rng([seed, index])
    scale = rng.uniform(55, 130)
    neck0 = np.array([rng.uniform(0.3, 0.7) * WIDTH, rng.uniform(0.3, 0.45) * HEIGHT])
    side = rng.choice([-1.0, 1.0])
    yaw0, pitch0 = rng.uniform(-25, 25), rng.uniform(-10, 10)
    object_size = 0.45 * rng.uniform(0.8, 1.25)
    table_y = rng.uniform(0.78, 0.92) * HEIGHT
    table_side = rng.choice([-1.0, 1.0])
    table_distance = rng.uniform(0.9, 2.2)
    # How far this person stretches to give, and how far they reach when not giving: the ranges overlap
    # across people, so the rule is clear within a video but fuzzier across videos.
    rest_reach = rng.uniform(0.0, 0.5)
    give_reach = min(1.0, rest_reach + rng.uniform(0.3, 0.6))
    hand_offset = rng.normal(0, 0.15, 2) + np.array([side * 0.15, 0.1])
    score0 = rng.uniform(-2, 2)
    hold_end = rng.uniform(0.2, 0.4)
    give_end = hold_end + rng.uniform(0.3, 0.4)
    point_start = give_end + (1 - give_end) / 2
    drift = np.zeros(2)
    name = f"video{index:02d}"
    frames = []
    for position in range(n_frames):
        t = position / n_frames
        drift = 0.9 * drift + rng.normal(0, 0.03, 2)
        neck = neck0 + drift * scale
        in_hand = t < give_end
        extended = hold_end <= t < give_end or t >= point_start
        label = int(in_hand and extended)
        reach = give_reach if extended else rest_reach
        extension = float(np.clip(reach + rng.normal(0, 0.08), 0.0, 1.0))
        joints = _skeleton(neck, side, extension, scale, rng)
        scores = rng.normal(8 + score0, 1.5, 17)
        hand = joints[9 if side > 0 else 10]
        if in_hand:
            centre = hand + scale * hand_offset + rng.normal(0, 0.05 * scale, 2)
        else:
            table = np.array([neck0[0] + table_side * table_distance * scale, table_y])
            centre = table + rng.normal(0, 0.05 * scale, 2)
        half = object_size * scale / 2
        record = {
            "video_name": name,
            "frame": position * FRAME_STEP,
            "width": WIDTH,
            "height": HEIGHT,
            "time_s": position * FRAME_STEP / FPS,
            "label": label if labelled else None,
            "objects": [[*(centre - half), *(centre + half)]],
            "people": [joints],
            "scores": scores,
            "scale": scale,
            "face": [yaw0 + rng.normal(0, 5), pitch0 + rng.normal(0, 4), rng.normal(0, 4)],
        }
        frames.append(_detections(record, label, rng, rates))
    return frames


def _people(
    joints: np.ndarray, scores: np.ndarray, scale: float, rng: np.random.Generator, rates: dict[str, float]
) -> tuple[list, list]:
    """Keypoints and boxes of the person, and now and then of a smaller distractor farther off."""
    keypoints = [[[float(x), float(y), float(s)] for (x, y), s in zip(joints, scores, strict=True)]]
    person_boxes = [_person_box(joints, scale)]
    if rng.random() < rates["distractor"]:
        far = joints * 0.4 + rng.uniform(0, 0.5) * np.array([WIDTH, HEIGHT])
        keypoints.append([[float(x), float(y), float(s)] for (x, y), s in zip(far, scores - 3, strict=True)])
        person_boxes.append(_person_box(far, 0.4 * scale))
    return keypoints, person_boxes


def _detections(frame: dict, label: int, rng: np.random.Generator, rates: dict[str, float]) -> dict:
    """Detector outputs for one frame: the true object, person and face, distractors, and misses."""
    scale = frame["scale"]
    objects = frame["objects"]
    object_scores = [float(rng.uniform(0.7, 0.99))]
    if rng.random() < rates["distractor"]:
        x, y = rng.uniform(0, WIDTH - 20), rng.uniform(0, HEIGHT - 20)
        objects.append([x, y, x + 0.15 * scale, y + 0.15 * scale])
        object_scores.append(float(rng.uniform(0.5, 0.8)))
    joints = frame["people"][0]
    keypoints, person_boxes = _people(joints, frame["scores"], scale, rng, rates)
    nose = joints[0]
    face_box = [nose[0] - 0.35 * scale, nose[1] - 0.45 * scale, nose[0] + 0.35 * scale, nose[1] + 0.4 * scale]
    faces = [{"yaw": frame["face"][0], "pitch": frame["face"][1], "roll": frame["face"][2], "box": face_box}]
    status = "ok"
    if rng.random() < rates["bad"]:
        status, objects, keypoints, person_boxes, faces = "unreadable image", [], [], [], []
    if not label and rng.random() < rates["no_object"]:
        objects, object_scores = [], []
    if rng.random() < rates["no_person"]:
        keypoints, person_boxes, faces = [], [], []
    if rng.random() < rates["no_face"]:
        faces = []
    objects = [[float(v) for v in box] for box in objects]
    person_boxes = [[float(v) for v in box] for box in person_boxes]
    faces = [{**face, "box": [float(v) for v in face["box"]], "score": 0.99} for face in faces]
    person = largest_index(person_boxes)
    return {
        "video_name": frame["video_name"],
        "frame": frame["frame"],
        "width": frame["width"],
        "height": frame["height"],
        "time_s": frame["time_s"],
        "status": status,
        "label": frame["label"],
        "object_detection": {
            "pred_boxes": objects,
            "scores": object_scores[: len(objects)],
            "labels": [OBJECT_CLASS] * len(objects),
            "selected": largest_index(objects),
        },
        "keypoint_detection": {
            "pred_boxes": person_boxes,
            "scores": [0.99] * len(person_boxes),
            "pred_keypoints": keypoints,
            "selected": person,
        },
        "head_pose_estimation": {
            "predictions": faces,
            "selected": select_face(
                [face["box"] for face in faces],
                keypoints[person] if person is not None else None,
                person_boxes[person] if person is not None else None,
            ),
        },
    }


def _person_box(joints: np.ndarray, scale: float) -> list[float]:
    return [
        float(joints[:, 0].min() - 0.3 * scale),
        float(joints[0, 1] - 0.6 * scale),
        float(joints[:, 0].max() + 0.3 * scale),
        float(joints[:, 1].max() + 0.2 * scale),
    ]


def synthetic_store(
    n_videos: int = 8,
    frames_per_video: int = 40,
    seed: int = 0,
    *,
    labelled: bool = True,
    p_no_object: float = 0.05,
    p_no_person: float = 0.02,
    p_no_face: float = 0.08,
    p_bad: float = 0.01,
    p_distractor: float = 0.15,
) -> FeatureStore:
    """A seeded store of `n_videos` × `frames_per_video` records (roughly a third of them handovers)."""
    rates = {
        "no_object": p_no_object,
        "no_person": p_no_person,
        "no_face": p_no_face,
        "bad": p_bad,
        "distractor": p_distractor,
    }
    frames = [
        FrameRecord.model_validate(frame)
        for index in range(n_videos)
        for frame in _video(index, frames_per_video, seed, rates, labelled)
    ]
    meta = StoreMeta(
        object_classes=[OBJECT_CLASS],
        config={"synthetic": True, "seed": seed, "n_videos": n_videos, "frames_per_video": frames_per_video},
    )
    return FeatureStore(meta=meta, frames=frames)


def write_store(store: FeatureStore, path: Path) -> Path:
    atomic_write_json(path, store)
    return Path(path)


def legacy_items(store: FeatureStore) -> list[dict]:
    """The store in the authors' released list layout (face boxes as [x, y, w, h], poses as [yaw, pitch, roll])."""
    items = []
    for record in store.frames:
        faces = record.head_pose_estimation.predictions
        items.append(
            {
                "video_name": record.video_name,
                "frame": record.frame,
                "label": record.label,
                "object_detection": {
                    "pred_boxes": record.object_detection.pred_boxes,
                    "scores": record.object_detection.scores,
                },
                "keypoint_detection": {
                    "pred_boxes": record.keypoint_detection.pred_boxes,
                    "scores": record.keypoint_detection.scores,
                    "pred_keypoints": record.keypoint_detection.pred_keypoints,
                },
                "head_pose_estimation": {
                    "predictions": [[face.yaw, face.pitch, face.roll] for face in faces],
                    "pred_boxes": [[b[0], b[1], b[2] - b[0], b[3] - b[1]] for b in (face.box for face in faces)],
                },
            }
        )
    return items
