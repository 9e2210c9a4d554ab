"""Perception: the three models of the paper behind one interface. `base.py` is the seam (`PerceptionModule`,
what extraction sees, and the tensor helpers the modules share); `objects.py`, `keypoints.py` and `headpose.py`
are Faster R-CNN, Keypoint R-CNN and MTCNN + Hopenet; `accel.py` prepares their models for inference (precision
fixes, and the speed-ups `HANDOVER_NO_ACCEL=1` switches off); `profiles.py` holds the `--profile`s and the
models each runs, `mediapipe_body.py` realtime's BlazePose and hand proxy, `mediapipe_hands.py` its opt-in hands,
`yolo.py` yolo's YOLO11n modules and `keypoint_headpose.py` their head pose from face keypoints; `weights.py` is
the weight registry and `catalog.py` builds, lists and fetches the models. `loop.py` runs them over frames in
batches (what `extract`, `predict` and live share, so no stage imports another), with `run_settings.py` (the
options as an `ExtractConfig`, and what they resolve to for one run) and `shards.py` (`--shard K/N`, Ray's blocks).
The names below are importable from here."""

import importlib

# name -> the module holding it
_WHERE = {
    "HeadPoseEstimator": "headpose",
    "KeypointDetector": "keypoints",
    "ObjectDetector": "objects",
    "PerceptionModule": "base",
    "build_modules": "catalog",
    "fetch_models": "catalog",
    "list_models": "catalog",
    "models_text": "catalog",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    """Each name imported at its first use: the models import torchvision (about 3 s), which the commands that read
    a feature store (`train`, `eval`, `predict` on a store) never need."""
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
