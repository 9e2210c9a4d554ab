"""The options of `handover extract`: `extract_config`, which turns command-line values into an `ExtractConfig`
(defined with every other setting in `handover_cli.config`, in `config/perception.py`; recorded in the store's
`meta.config`) and checks them before any model loads, `profile_config` (the profile's values for those not
given, as extract, predict and the Python API build it), and `Setup`, what the options resolve to for one run
(modules, frame plan, device, precision). The precisions live beside the device resolver, in
`handover_cli.devices`."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from handover_cli.config import DEFAULT_PROFILE, ExtractConfig, check_profile, option_error
from handover_cli.errors import InputError
from handover_cli.io.frame_sources import FramePlan, SliceOptions
from handover_cli.io.video import check_selection
from handover_cli.perception.profiles import PROFILES, TAKEN_WITH_OBJECTS, WITH_SETUP, Profile, profile_options
from handover_cli.perception.shards import parse_shard


def extract_config(**options: Any) -> ExtractConfig:
    """An ExtractConfig from command-line values; a bad value is one line naming the option."""
    values = {name: str(value) if isinstance(value, Path) else value for name, value in options.items()}
    if "profile" in values:  # a profile of no name in its own words, as --help lists them
        check_profile(values["profile"])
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
    profile = PROFILES[config.profile]
    if config.hands and not profile.setup:
        raise InputError(f"--hands: only with {WITH_SETUP} (MediaPipe Hands; this is --profile {config.profile})")
    if config.objects is not None and not profile.setup:
        raise InputError(
            f"--objects {config.objects}: only with {WITH_SETUP} (--profile {config.profile} runs its own "
            "detector; choose it with --detector or --profile)"
        )
    if profile.not_taken:
        _check_taken(config, profile)
    return config


def profile_config(values: Mapping[str, Any], given: Collection[str]) -> ExtractConfig:
    """The ExtractConfig of perception `values` and their `profile` (default: accurate), the profile's value in
    place of every option not in `given`: the one way extract, predict and the Python API build it."""
    options = dict(values)
    profile = options.pop("profile", DEFAULT_PROFILE)
    return extract_config(**profile_options(profile, options, set(given)))


def slice_options(config: ExtractConfig) -> SliceOptions:
    """The video frames an extract run keeps."""
    return SliceOptions(every=config.every, fps=config.fps, start=config.start, end=config.end)


def _check_taken(config: ExtractConfig, profile: Profile) -> None:
    """One line for an option the profile's models do not take."""
    taken = TAKEN_WITH_OBJECTS.get(config.objects or profile.objects, set())
    for name, why in profile.not_taken.items():
        if getattr(config, name) is not None and name not in taken:
            raise InputError(f"--{name.replace('_', '-')}: not with --profile {config.profile} ({why})")
    if config.detector != "resnet50":
        raise InputError(
            f"--detector {config.detector}: not with --profile {config.profile} (it runs {profile.objects_named})"
        )


@dataclass
class Setup:
    modules: dict
    plan: FramePlan
    device: torch.device
    precision: str
    order: dict | None = None  # with --shard: what merge needs of the whole plan (shards.plan_order)
