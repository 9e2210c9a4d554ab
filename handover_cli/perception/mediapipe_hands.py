"""`extract --profile realtime --hands`: MediaPipe Hands (palm detection + hand landmarks lite, inside the
`mediapipe==0.10.21` wheel) beside BlazePose, each hand's 21 landmarks with its handedness and score.

It is opt-in: with a hand in view it costs 40-53 ms a frame on a 2-core AVX2 CPU (docs/perception.md), which
does not fit realtime's 10 frames/s beside the pose. Each image runs alone (static-image mode), as the pose does.
MediaPipe names handedness as if the image were mirrored (a selfie camera); frames here are not, so its `Left` is
the subject's right hand, and the store keeps the subject's side, as the COCO keypoints do.
"""

from __future__ import annotations

import numpy as np

from handover_cli.schemas import Hand, ModelInfo

MAX_HANDS = 2
SUBJECT_SIDE = {"Left": "right", "Right": "left"}  # MediaPipe's mirrored label -> the subject's hand


def hands_from_result(found, width: int, height: int) -> list[Hand]:
    """MediaPipe Hands' result as the store's hands: landmarks in pixels, z in the same scale as x (MediaPipe's
    depth from the wrist, smaller is nearer the camera)."""
    hands = []
    for marks, label in zip(found.multi_hand_landmarks or [], found.multi_handedness or [], strict=True):
        best = label.classification[0]
        points = [[mark.x * width, mark.y * height, mark.z * width] for mark in marks.landmark]
        hands.append(Hand(side=SUBJECT_SIDE[best.label], score=float(best.score), landmarks=points))
    return hands


class HandLandmarks:
    """MediaPipe Hands on one image at a time, loaded by the BlazePose module that carries it."""

    model = ModelInfo(role="keypoints", name="hand-landmark-lite", weights="mediapipe-0.10.21")

    def __init__(self):
        self.hands = None

    def load(self, solution, silenced) -> None:
        """`solution`: mediapipe's hands module; `silenced`: the context that keeps its C++ logging off stderr."""
        with silenced():
            self.hands = solution.Hands(static_image_mode=True, max_num_hands=MAX_HANDS, model_complexity=0)
            self.hands.process(np.zeros((64, 64, 3), np.uint8))  # waits for the graph's threads to open its models

    def __call__(self, image: np.ndarray) -> list[Hand]:
        height, width = image.shape[:2]
        return hands_from_result(self.hands.process(image), width, height)
