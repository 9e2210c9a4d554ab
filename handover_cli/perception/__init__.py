"""Perception: the three models of the paper behind one interface. `base.py` is the seam (`PerceptionModule`,
what extraction sees, and the tensor helpers the modules share); `objects.py`, `keypoints.py` and `headpose.py`
are Faster R-CNN, Keypoint R-CNN and MTCNN + Hopenet; `accel.py` prepares their models for inference (precision
fixes, and the speed-ups `HANDOVER_NO_ACCEL=1` switches off); `profiles.py` holds the `--profile`s and the
models each runs, `yolo.py` realtime's YOLO11n modules and `keypoint_headpose.py` its head pose from face
keypoints; `weights.py` is the weight registry and `catalog.py` builds, lists and fetches the models. The names
below are importable from here."""

from handover_cli.perception.base import PerceptionModule
from handover_cli.perception.catalog import build_modules, fetch_models, list_models
from handover_cli.perception.headpose import HeadPoseEstimator
from handover_cli.perception.keypoints import KeypointDetector
from handover_cli.perception.objects import ObjectDetector

__all__ = [
    "HeadPoseEstimator",
    "KeypointDetector",
    "ObjectDetector",
    "PerceptionModule",
    "build_modules",
    "fetch_models",
    "list_models",
]
