"""The options of `handover extract`: `ExtractConfig` (recorded in the store's `meta.config`), `extract_config`,
which turns command-line values into one and checks them before any model loads, and `Setup`, what the options
resolve to for one run (modules, frame plan, device, precision). The precisions live beside the device resolver,
in `handover_cli.devices`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from pydantic import Field, ValidationError

from handover_cli.config import option_error
from handover_cli.devices import DeviceName, PrecisionName
from handover_cli.errors import InputError
from handover_cli.io.frames import FramePlan, SliceOptions
from handover_cli.io.video import check_selection
from handover_cli.perception.profiles import NOT_FOR_REALTIME
from handover_cli.schemas import MAX_DETECTOR_SIDE, MIN_DETECTOR_SIDE, Strict
from handover_cli.stages.extract.shards import parse_shard


class ExtractConfig(Strict):
    """Every option of `handover extract`; recorded in the store's `meta.config`."""

    profile: Literal["accurate", "fast", "realtime"] = Field(
        default="accurate", description="which perception models run (perception/profiles.py)"
    )
    detector: Literal["resnet50", "mobilenet"] = "resnet50"
    detector_weights: str | None = Field(default=None, description="fine-tuned detector checkpoint")
    object_classes: list[str] = Field(default=["apple"], min_length=1, description="COCO names, or 'any'")
    object_score: float = Field(default=0.85, ge=0, le=1)
    person_score: float = Field(default=0.85, ge=0, le=1)
    face_prob: float = Field(default=0.95, ge=0, le=1)
    headpose_weights: str | None = None
    device: DeviceName = "auto"
    precision: PrecisionName = "auto"
    batch_size: int = Field(default=4, ge=1, le=1024)
    workers: int = Field(default=2, ge=0, le=64, description="threads decoding frames ahead of the models; 0 = inline")
    min_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's shorter side (800)"
    )
    max_size: int | None = Field(
        default=None, ge=MIN_DETECTOR_SIDE, le=MAX_DETECTOR_SIDE, description="detector input's longer side cap (1333)"
    )
    every: int = Field(default=1, ge=1, description="video inputs: every Nth frame")
    fps: float | None = Field(default=None, gt=0, description="video inputs: resample to this rate")
    start: float | None = Field(default=None, ge=0, description="video inputs: from this time (s)")
    end: float | None = Field(default=None, gt=0, description="video inputs: up to this time (s)")
    shard: str | None = Field(default=None, description="K/N: only the Kth of N parts of the frames, by key")

    def slice_options(self) -> SliceOptions:
        return SliceOptions(every=self.every, fps=self.fps, start=self.start, end=self.end)


def extract_config(**options: Any) -> ExtractConfig:
    """An ExtractConfig from command-line values; a bad value is one line naming the option."""
    values = {name: str(value) if isinstance(value, Path) else value for name, value in options.items()}
    try:
        config = ExtractConfig(**values)
    except ValidationError as err:
        raise option_error(err) from err
    # Up front, whatever the inputs: a bad value is reported before any model loads.
    check_selection(config.every, config.fps, config.start, config.end)
    if config.shard is not None:
        parse_shard(config.shard)
    if config.min_size is not None and config.max_size is not None and config.min_size > config.max_size:
        raise InputError(f"--min-size {config.min_size}: must not exceed --max-size {config.max_size}")
    if config.profile == "realtime":
        _check_realtime(config)
    return config


def _check_realtime(config: ExtractConfig) -> None:
    """One line for an option the realtime profile's models do not take."""
    for name, why in NOT_FOR_REALTIME.items():
        if getattr(config, name) is not None:
            raise InputError(f"--{name.replace('_', '-')}: not with --profile realtime ({why})")
    if config.detector != "resnet50":
        raise InputError(f"--detector {config.detector}: not with --profile realtime (it runs yolo11n)")


@dataclass
class Setup:
    modules: dict
    plan: FramePlan
    device: torch.device
    precision: str
    order: dict | None = None  # with --shard: what merge needs of the whole plan (shards.plan_order)
