"""`--profile realtime`'s body and object: MediaPipe BlazePose (full, complexity 1; Apache-2.0, its models inside
the `mediapipe==0.10.21` wheel, so nothing is downloaded) and the held-object proxy read off its hand points.

BlazePose finds one person per image (the most prominent; a second person is not seen). Its 33 landmarks become
the store's 17 COCO keypoints (`COCO_FROM_BLAZEPOSE`, the subject's left and right in both), in pixels, each scored
with the logit of BlazePose's visibility (the store's keypoint scores are logits, as Keypoint R-CNN's and YOLO's);
a point outside the image or with visibility under `VISIBILITY_FLOOR` is scored `HIDDEN` (BlazePose extrapolates
body parts it cannot see, at visibility <= 0.32 on ../shared/fixtures/astronaut.png). Beside them the store keeps
each keypoint's world coordinates (x, y, z in metres, hip-centred, +z away from the camera) and the wrist, pinky,
index and thumb of each hand (`HAND_POINTS`), which the proxy reads.

Each image runs alone in static-image mode (no tracking): a frame's record does not depend on the frames before
it, so shards, Ray blocks and resumed runs agree.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import math
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch

from handover_cli.errors import InputError, first_line
from handover_cli.perception.base import NotLoadedError, check_image
from handover_cli.perception.mediapipe_hands import HandLandmarks
from handover_cli.perception.weights import WeightStatus
from handover_cli.schemas import Hand, KeypointDetection, ModelInfo, ObjectDetection

MEDIAPIPE_VERSION = "0.10.21"
INSTALL = f"pip install --no-deps mediapipe=={MEDIAPIPE_VERSION} 'handover-cli[mediapipe]'"
POSE_FILE = Path("modules") / "pose_landmark" / "pose_landmark_full.tflite"  # inside the mediapipe package
# BlazePose's landmark index of each COCO keypoint, in COCO's order.
COCO_FROM_BLAZEPOSE = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
# Per hand, left then right: wrist, pinky, index, thumb (BlazePose's 15/16, 17/18, 19/20, 21/22).
HAND_POINTS = ((15, 17, 19, 21), (16, 18, 20, 22))
VISIBILITY_FLOOR = 0.5
LOGIT_CLIP = 1e-6
HIDDEN = math.log(LOGIT_CLIP / (1 - LOGIT_CLIP))  # the score of a keypoint marked not visible
# The person's score: the mean visibility of the shoulders, which a seated person at a table keeps in view.
SCORE_POINTS = (11, 12)
# The proxy's box: a square around the hand points' centre, this many times their extent on a side (a held
# object reaches past the fingers), and at least a quarter of the shoulder width.
HAND_BOX_SCALE = 2.0
HAND_BOX_MIN_SHOULDERS = 0.25
HAND_LABEL = "hand"


def _logit(visibility: float) -> float:
    p = min(max(visibility, LOGIT_CLIP), 1 - LOGIT_CLIP)
    return math.log(p / (1 - p))


def _score(visibility: float, x: float, y: float, width: int, height: int) -> float:
    inside = 0 <= x < width and 0 <= y < height
    return _logit(visibility) if inside and visibility >= VISIBILITY_FLOOR else HIDDEN


def person_from_landmarks(landmarks, world, width: int, height: int) -> KeypointDetection:
    """One BlazePose result (its normalised `landmarks` and metric `world` landmarks) as the store's person."""
    points = [
        [mark.x * width, mark.y * height, _score(mark.visibility, mark.x * width, mark.y * height, width, height)]
        for mark in landmarks
    ]
    keypoints = [points[i] for i in COCO_FROM_BLAZEPOSE]
    seen = [point for point in keypoints if point[2] > HIDDEN] or keypoints
    xs = [min(max(point[0], 0.0), width) for point in seen]
    ys = [min(max(point[1], 0.0), height) for point in seen]
    score = float(np.mean([landmarks[i].visibility for i in SCORE_POINTS]))
    return KeypointDetection(
        pred_boxes=[[min(xs), min(ys), max(xs), max(ys)]],
        scores=[score],
        pred_keypoints=[keypoints],
        world_keypoints=[[[world[i].x, world[i].y, world[i].z] for i in COCO_FROM_BLAZEPOSE]],
        hand_points=[[points[i] for side in HAND_POINTS for i in side]],
    )


@contextlib.contextmanager
def native_stderr_silenced() -> Iterator[None]:
    """File descriptor 2 pointed at /dev/null. MediaPipe's C++ logging (TFLite's `INFO: Created TensorFlow Lite
    XNNPACK delegate`, absl's `W0000 ...` lines) writes there directly, not through Python, and neither
    GLOG_minloglevel nor TF_CPP_MIN_LOG_LEVEL reaches it; it logs while a graph starts and on its first frames."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to silence
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def import_solution(name: str):
    """One of MediaPipe's solutions (`pose`, `hands`), or one line saying how to install mediapipe."""
    try:
        return importlib.import_module(f"mediapipe.python.solutions.{name}")
    except ImportError as err:
        raise InputError(
            f"--profile realtime needs the mediapipe package, which is not installed ({first_line(err)}); "
            f"run `{INSTALL}` (see docs/perception.md)"
        ) from err


def blazepose_status() -> WeightStatus:
    """`models list`'s BlazePose row: its model file inside the mediapipe wheel, or how to install that."""
    spec = importlib.util.find_spec("mediapipe")
    folders = (spec.submodule_search_locations or []) if spec is not None else []
    path = Path(folders[0]) / POSE_FILE if folders else None
    present = path is not None and path.is_file()
    return WeightStatus(
        name="blazepose-full",
        role="keypoints",
        summary="MediaPipe BlazePose full, inside the mediapipe wheel (--profile realtime)",
        file=POSE_FILE.name,
        path=str(path) if present else INSTALL,
        present=present,
        size_mib=round(path.stat().st_size / 2**20, 3) if present else None,
    )


class BlazePoseDetector:
    """BlazePose on each image: [] or the one person, kept when the shoulders' mean visibility >= `score`.

    Its C++ logging is silenced while the graph starts and until the first person is found (the landmark model
    logs on its first run); later frames run with stderr as it is, so nothing else written meanwhile is lost."""

    role = "keypoints"

    def __init__(self, score: float = 0.5, hands: bool = False):
        self.score = float(score)
        self.pose = None
        self.hand_model = HandLandmarks() if hands else None
        self.warmed = False

    def models(self) -> list[ModelInfo]:
        pose = ModelInfo(role="keypoints", name="blazepose-full", weights=f"mediapipe-{MEDIAPIPE_VERSION}")
        return [pose] + ([HandLandmarks.model] if self.hand_model is not None else [])

    def missing_weights(self) -> list[str]:
        if importlib.util.find_spec("mediapipe") is not None:
            return []
        return [f"mediapipe (BlazePose, its models inside the wheel) is not installed: run `{INSTALL}`"]

    def load(self, device: torch.device, precision: str) -> None:
        """MediaPipe runs on the CPU in float32 (TFLite with XNNPACK) whatever the device and precision."""
        solution = import_solution("pose")
        try:
            with native_stderr_silenced():
                self.pose = solution.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=False)
                # The graph opens its models in its own threads, logging as it does: a blank frame waits for them.
                self.pose.process(np.zeros((64, 64, 3), np.uint8))
            if self.hand_model is not None:
                self.hand_model.load(import_solution("hands"), native_stderr_silenced)
        except (AttributeError, RuntimeError) as err:
            import google.protobuf  # noqa: PLC0415 - only to name the version in the error

            raise InputError(
                f"mediapipe {MEDIAPIPE_VERSION} cannot start its pose graph ({first_line(err)}); it needs protobuf "
                f"4.25 to 5.29 (this has {google.protobuf.__version__}): run `pip install protobuf==5.29.5`"
            ) from err

    def __call__(self, images: list[np.ndarray]) -> list[KeypointDetection]:
        if self.pose is None:
            raise NotLoadedError("BlazePoseDetector.load() must be called first")
        results = []
        for image in images:
            check_image(image)
            image = np.require(image, requirements=("C",))
            with native_stderr_silenced() if not self.warmed else contextlib.nullcontext():
                found = self.pose.process(image)
                hands = self.hand_model(image) if self.hand_model is not None else []
            self.warmed = self.warmed or (found.pose_landmarks is not None and (self.hand_model is None or bool(hands)))
            results.append(self._person(found, image.shape, hands))
        return results

    def _person(self, found, shape: tuple[int, ...], hands: list[Hand]) -> KeypointDetection:
        if found.pose_landmarks is None:
            return KeypointDetection(hands=hands)
        height, width = shape[:2]
        person = person_from_landmarks(
            found.pose_landmarks.landmark, found.pose_world_landmarks.landmark, width, height
        )
        return (
            person.model_copy(update={"hands": hands})
            if person.scores[0] >= self.score
            else KeypointDetection(hands=hands)
        )


def holding_side(points: Sequence[Sequence[float]], world: Sequence[Sequence[float]] | None) -> int | None:
    """0 (the person's left hand) or 1 (right): of the hands whose wrist is visible, the one held highest above its
    elbow (the forearm raised most), in metres where the store has world keypoints, else in pixels; None when
    neither is visible. A hand holding something up raises its forearm; one resting on a table or hanging does
    not. (How far a wrist reaches from the shoulders, depth towards the camera included, picked the resting hand
    on the CORSMAL clip: docs/perception.md.)"""
    elbows, wrists = (7, 8), (9, 10)
    frame = world if world else points
    raised = {
        side: frame[elbow][1] - frame[wrist][1]  # image and world y both point down
        for side, (elbow, wrist) in enumerate(zip(elbows, wrists, strict=True))
        if points[wrist][2] > HIDDEN
    }
    return max(raised, key=lambda side: (raised[side], -side)) if raised else None


def hand_box(hand: Sequence[Sequence[float]], shoulder_width: float) -> list[float]:
    """The proxy's square around one hand's wrist, pinky, index and thumb points."""
    xs, ys = [point[0] for point in hand], [point[1] for point in hand]
    side = max(HAND_BOX_SCALE * max(max(xs) - min(xs), max(ys) - min(ys)), HAND_BOX_MIN_SHOULDERS * shoulder_width)
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    return [cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2]


class HandProxy:
    """The held-object proxy: any object a person holds out is where their hand is, so the object is the region
    around the hand that holds it (`holding_side`), from the keypoint module's hand points (it costs
    nothing beyond the pose). Its score is the wrist's visibility; `--object-classes` does not apply."""

    role = "object"
    reads_keypoints = True

    def __init__(self, score: float = 0.5):
        self.score = float(score)

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role="object", name="hand-proxy", weights="none")]

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device: torch.device, precision: str) -> None:
        """Nothing to load: the box is geometry."""

    def from_keypoints(self, people: list[KeypointDetection]) -> list[ObjectDetection]:
        return [self._objects(detection) for detection in people]

    def _objects(self, detection: KeypointDetection) -> ObjectDetection:
        boxes, scores = [], []
        for index, points in enumerate(detection.pred_keypoints):
            if index >= len(detection.hand_points):
                continue
            world = detection.world_keypoints[index] if index < len(detection.world_keypoints) else None
            side = holding_side(points, world)
            if side is None:
                continue
            score = 1 / (1 + math.exp(-points[9 + side][2]))
            if score >= self.score:
                shoulders = math.dist(points[5][:2], points[6][:2])
                boxes.append(hand_box(detection.hand_points[index][4 * side : 4 * side + 4], shoulders))
                scores.append(score)
        return ObjectDetection(pred_boxes=boxes, scores=scores, labels=[HAND_LABEL] * len(boxes))

    def __call__(self, images: list[np.ndarray]) -> list[ObjectDetection]:
        raise TypeError("HandProxy reads the keypoint module's results: call from_keypoints(people)")
