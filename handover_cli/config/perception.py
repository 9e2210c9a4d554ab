"""What runs on frames: `ExtractConfig` (extract's options and predict's perception, recorded in a store's
`meta.config`), `LiveOptions` (a live source and how it is run) and `FinetuneConfig` (`finetune-detector`)."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import AliasChoices, ConfigDict, Field, field_validator

from handover_cli.config.strict import MAX_SEED, Strict
from handover_cli.devices import DeviceName, PrecisionName
from handover_cli.errors import InputError

# The detector's input sides (--min-size / --max-size): a smaller input breaks the detector's feature pyramid.
MIN_DETECTOR_SIDE, MAX_DETECTOR_SIDE = 32, 8192
# torchvision's detector input sides, which extract keeps unless told (--min-size / --max-size) and fine-tuning uses.
DETECTOR_MIN_SIZE, DETECTOR_MAX_SIZE = 800, 1333
MAX_ITERATIONS = 10_000_000
# Slicing's defaults (`slice`; `EVERY` is also extract's for video inputs): every frame, as JPEG of quality 95.
EVERY, SLICE_FORMAT, SLICE_QUALITY = 1, "jpg", 95
# `render-skeleton`'s image side: the skeleton baseline's input, as the paper drew it.
SKELETON_SIZE = 224
# A day: beyond it a wait overflows the platform's timeout (threading.TIMEOUT_MAX) and no source is that slow.
MAX_STALL_S = 86_400.0
# The paper's perception (the accurate profile's): the defaults of extract's options, and of each module built
# without them (perception/catalog.py, objects.py, keypoints.py, headpose.py).
DEFAULT_PROFILE = "accurate"
# The perception profiles (`--profile`; what each brings is `perception.profiles`'): the one list of their names.
ProfileName = Literal["accurate", "fast", "realtime", "yolo"]
PROFILE_NAMES: tuple[str, ...] = get_args(ProfileName)
DEFAULT_DETECTOR = "resnet50"
OBJECT_CLASSES = ("apple",)
OBJECT_SCORE = 0.85
PERSON_SCORE = 0.85
FACE_PROB = 0.95


def check_profile(profile: str) -> str:
    """`profile`, if it names a profile: the one check of a profile's name and its words, before the profile's
    values fill the options (`perception.profiles.profile_options`) or its models are fetched."""
    if profile not in PROFILE_NAMES:
        raise InputError(f"--profile {profile}: unknown profile; choose one of {', '.join(PROFILE_NAMES)}")
    return profile


class ExtractConfig(Strict):
    """Every option of `handover extract`; recorded in the store's `meta.config`."""

    profile: ProfileName = Field(
        default=DEFAULT_PROFILE, description="which perception models run (perception/profiles.py)"
    )
    detector: Literal["resnet50", "mobilenet"] = DEFAULT_DETECTOR
    objects: Literal["hand", "resnet50", "mobilenet", "yolo11n"] | None = Field(
        default=None, description="--profile realtime's objects: the hand proxy (default) or a detector"
    )
    hands: bool = Field(default=False, description="--profile realtime: MediaPipe Hands' 21 landmarks per hand too")
    detector_weights: str | None = Field(default=None, description="fine-tuned detector checkpoint")
    object_classes: list[str] = Field(default=list(OBJECT_CLASSES), min_length=1, description="COCO names, or 'any'")
    object_score: float = Field(default=OBJECT_SCORE, ge=0, le=1)
    person_score: float = Field(default=PERSON_SCORE, ge=0, le=1)
    face_prob: float = Field(default=FACE_PROB, ge=0, le=1)
    headpose_weights: str | None = None
    device: DeviceName = "auto"
    precision: PrecisionName = "auto"
    batch_size: int = Field(default=4, ge=1, le=1024)
    workers: int = Field(default=2, ge=0, le=64, description="threads decoding frames ahead of the models; 0 = inline")
    min_size: int | None = Field(
        default=None,
        ge=MIN_DETECTOR_SIDE,
        le=MAX_DETECTOR_SIDE,
        description=f"detector input's shorter side ({DETECTOR_MIN_SIZE})",
    )
    max_size: int | None = Field(
        default=None,
        ge=MIN_DETECTOR_SIDE,
        le=MAX_DETECTOR_SIDE,
        description=f"detector input's longer side cap ({DETECTOR_MAX_SIZE})",
    )
    every: int = Field(default=EVERY, ge=1, description="video inputs: every Nth frame")
    fps: float | None = Field(default=None, gt=0, description="video inputs: resample to this rate")
    start: float | None = Field(default=None, ge=0, description="video inputs: from this time (s)")
    end: float | None = Field(default=None, gt=0, description="video inputs: up to this time (s)")
    shard: str | None = Field(default=None, description="K/N: only the Kth of N parts of the frames, by key")


class LiveOptions(Strict):
    """`predict --camera/--source`: the live source (a camera, or a stream or video file), how stale a frame may
    be, how long a silent source is waited for, the output, the preview's port (`preview`; the older name
    `preview_port` is read too)."""

    model_config = ConfigDict(frozen=True)

    camera: int | None = Field(default=None, description="a local camera's index (OpenCV); its range is the opener's")
    source: str | None = Field(default=None, description="an RTSP/HTTP stream's URL, or a video file")
    realtime: bool = Field(default=False, description="a source file played at its own frame rate")
    max_latency: float | None = Field(default=None, gt=0, description="seconds; older frames are skipped")
    stall_timeout: float = Field(
        default=5.0, gt=0, le=MAX_STALL_S, description="seconds without a frame before giving up"
    )
    events_only: bool = False
    preview: int | None = Field(
        default=None,
        ge=0,
        le=65535,
        validation_alias=AliasChoices("preview", "preview_port"),  # its name before it was the flag's
        description="the MJPEG preview's port on 127.0.0.1; 0 picks a free port",
    )


class FinetuneConfig(Strict):
    coco: str = Field(description="COCO-format annotation file")
    images: str = Field(description="folder holding the annotation file's images")
    categories: list[str] = Field(min_length=1, description="COCO category names to detect")
    arch: Literal["resnet50", "mobilenet"] = "resnet50"
    iterations: int = Field(default=6000, ge=1, le=MAX_ITERATIONS)
    batch_size: int = Field(default=2, ge=1, le=1024)
    lr: float = Field(default=1e-4, gt=0)
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_iterations: int = Field(default=100, description="linear learning-rate warm-up")
    val_fraction: float = Field(default=0.2, ge=0, lt=1, description="part of the subset's images held out for box AP")
    min_size: int = Field(
        default=DETECTOR_MIN_SIZE,
        ge=MIN_DETECTOR_SIDE,
        le=MAX_DETECTOR_SIDE,
        description="shorter image side the detector resizes to",
    )
    max_size: int = Field(default=DETECTOR_MAX_SIZE, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE)
    rois_per_image: int = Field(default=512, ge=1, description="proposals sampled per image for the box head's loss")
    from_scratch: bool = Field(default=False, description="random initialisation instead of the COCO weights")
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    device: DeviceName = "auto"

    @field_validator("max_size")
    @classmethod
    def _not_below_min_size(cls, max_size: int, info) -> int:
        min_size = info.data.get("min_size")
        if min_size is not None and max_size < min_size:
            raise ValueError(f"must not be below the shorter side ({min_size})")
        return max_size
