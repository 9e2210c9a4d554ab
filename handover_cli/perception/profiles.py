"""The perception profiles (`--profile` of `extract` and `predict`): which models run, and the option values they
bring for the options not given on the command line.

- `accurate`: the paper's models at torchvision's 800 px: Faster R-CNN ResNet-50 v2, Keypoint R-CNN, MTCNN +
  Hopenet.
- `fast`: the same kinds of model, smaller: the MobileNet detector, both detectors at a shorter side of 320 px.
- `realtime`: MediaPipe BlazePose (one person, 17 COCO keypoints with world coordinates), head pose read off its
  face keypoints and the held-object proxy around the hand that holds it (any object, not COCO's classes);
  Apache-2.0, its models inside the mediapipe wheel. Its scores are BlazePose's, so its thresholds differ.
- `yolo`: ultralytics YOLO11n + YOLO11n-pose at 512 px (the longer side) and head pose read off the face
  keypoints; needs the optional ultralytics package (AGPL-3.0). Before MediaPipe this was `realtime`: a store or
  run that records `realtime` with YOLO's models is `yolo` (`recorded_profile`).

A store records its profile (`meta.config.profile`; a store from before profiles is `accurate`), a run folder the
profile of the store it was trained on; `merge` refuses stores of two profiles and `predict` warns when a model
meets detections of another profile than it was trained on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from handover_cli.config import DEFAULT_PROFILE, check_profile

# yolo's input, the longer side: a 640x480 frame runs at 512x384, a third cheaper than unscaled, which is what
# kept 5 frames/s on an AVX2 core shared with other work (docs/benchmarks.md); --max-size 640 for small objects.
YOLO_SIZE = 512
_HEADPOSE = "Hopenet's; --profile {} reads head pose off the face keypoints"


@dataclass(frozen=True)
class Profile:
    """One `--profile`: the option values it brings (`values`, for the options not given) and the options its
    models do not take, each with what to do instead (`not_taken`); `objects`, its object source in place of
    `--detector` (None: the torchvision detector `--detector` names, beside Keypoint R-CNN and MTCNN + Hopenet),
    as a refusal of `--detector` names it (`objects_named`); `pose`, its keypoint model; `setup`, whether it
    takes and records `--objects` and `--hands`."""

    values: dict[str, Any] = field(default_factory=dict)
    not_taken: dict[str, str] = field(default_factory=dict)
    objects: str | None = None
    objects_named: str = ""
    pose: str = "keypoint-rcnn"
    setup: bool = False


# One entry per name of `config.PROFILE_NAMES`; nothing else names a profile to decide what it runs or takes.
PROFILES: dict[str, Profile] = {
    "accurate": Profile(),
    "fast": Profile(values={"detector": "mobilenet", "min_size": 320, "max_size": 512}),
    "realtime": Profile(
        values={"object_score": 0.5, "person_score": 0.5, "face_prob": 0.5},
        not_taken={
            "detector_weights": "a fine-tuned Faster R-CNN; --profile realtime's object is the hand that holds it",
            "headpose_weights": _HEADPOSE.format("realtime"),
            "min_size": "BlazePose scales each frame itself; leave --min-size out",
            "max_size": "BlazePose scales each frame itself; leave --max-size out",
        },
        objects="hand",
        objects_named="the hand proxy, or the detector --objects names",
        pose="blazepose",
        setup=True,
    ),
    "yolo": Profile(
        values={"object_score": 0.5, "person_score": 0.5, "face_prob": 0.5, "max_size": YOLO_SIZE},
        not_taken={
            "detector_weights": "a fine-tuned Faster R-CNN; --profile yolo runs yolo11n",
            "headpose_weights": _HEADPOSE.format("yolo"),
            "min_size": "--profile yolo letterboxes each frame to --max-size (its longer side); leave --min-size out",
        },
        objects="yolo11n",
        objects_named="yolo11n",
        pose="yolo11n-pose",
    ),
}
# The profiles that take `--objects` and `--hands` (realtime), as the refusal of those options names them.
WITH_SETUP = " or ".join(f"--profile {name}" for name, profile in PROFILES.items() if profile.setup)
# What realtime takes beside its pose with `--objects DETECTOR`: that detector's options.
TAKEN_WITH_OBJECTS = {
    "resnet50": {"detector_weights", "min_size", "max_size"},
    "mobilenet": {"detector_weights", "min_size", "max_size"},
    "yolo11n": {"max_size"},
}
# The models a store made by `realtime` before MediaPipe records (then YOLO's): such a store is `yolo`'s; one of
# realtime with MediaPipe records BlazePose (and with `--objects yolo11n`, yolo11n beside it).
YOLO_MODELS = ("yolo11n", "yolo11n-pose")
BLAZEPOSE = "blazepose-full"


def profile_options(profile: str, options: dict, given: set[str]) -> dict:
    """`options` with the profile's value for every option the user did not give, and the profile itself."""
    check_profile(profile)
    return {
        **options,
        **{name: value for name, value in PROFILES[profile].values.items() if name not in given},
        "profile": profile,
    }


def recorded_setup(profile: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """The object source and `--hands` of a profile that takes them (realtime) as `config` (a store's meta.config,
    an extract config's values) has them, {} for another: `predict` warns when a model meets detections made with
    others than it was trained on."""
    chosen = PROFILES.get(profile, PROFILES[DEFAULT_PROFILE])
    if not chosen.setup:
        return {}
    return {"objects": config.get("objects") or chosen.objects, "hands": bool(config.get("hands"))}


def recorded_profile(config: Mapping[str, Any], models: Sequence[str] = ()) -> str:
    """The profile a store's `meta.config` (or a run's record of it) names, given the names of the models it
    records (a run's `perception_models`): stores from before profiles are accurate, and `realtime` with YOLO's
    models (from before MediaPipe) is yolo."""
    profile = str(config.get("profile") or DEFAULT_PROFILE)
    old_realtime = set(models) & set(YOLO_MODELS) and BLAZEPOSE not in models
    return "yolo" if profile == "realtime" and old_realtime else profile
