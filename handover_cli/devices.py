"""The one place a `--device` value becomes a torch device, and the one type every config gives it."""

from __future__ import annotations

import os
import re
from typing import TYPE_CHECKING, Annotated

from pydantic import AfterValidator, Field
from pydantic_core import PydanticCustomError

from handover_cli.errors import InputError

if TYPE_CHECKING:
    import torch

DEVICE_NAMES = "auto, cpu, cuda, cuda:N or mps"
_DEVICE = re.compile(r"auto|cpu|mps|cuda(:[0-9]+)?")


def _device_name(value: str) -> str:
    if not _DEVICE.fullmatch(value):
        raise PydanticCustomError("device", f"use {DEVICE_NAMES}")
    return value


# Every config's device field: the spelling is checked up front; whether the device exists is resolve_device's
# question, asked where the models run (a Ray worker's GPU is not the driver's).
DeviceName = Annotated[str, AfterValidator(_device_name), Field(description=DEVICE_NAMES)]


def resolve_device(requested: str) -> torch.device:
    """`auto`: CUDA, then Apple's MPS, then the CPU; `cuda:N` names a GPU; an unavailable device is a user error."""
    import torch  # here, so that the configs' schemas load without torch

    cuda, mps = torch.cuda.is_available(), torch.backends.mps.is_available()
    if requested == "auto":
        return torch.device("cuda" if cuda else "mps" if mps else "cpu")
    if not _DEVICE.fullmatch(requested):
        raise InputError(f"unknown device {requested!r}; use {DEVICE_NAMES}")
    kind, _, index = requested.partition(":")
    if kind == "cuda" and not cuda:
        raise InputError(f"--device {requested}: no CUDA device is available to torch; use --device cpu (or auto)")
    count = torch.cuda.device_count() if index else 0
    if index and int(index) >= count:
        raise InputError(f"--device {requested}: torch sees {count} GPU(s), cuda:0 to cuda:{count - 1}; pick one")
    if kind == "mps" and not mps:
        raise InputError("--device mps: Apple's MPS backend is not available; use --device cpu (or auto)")
    return torch.device(requested)


def free_memory(device: torch.device) -> int | None:
    """Bytes a new allocation on `device` can take now without pushing others out (the CPU: the memory Linux calls
    available, else what is free); None where it cannot tell (MPS, an unknown platform)."""
    import torch

    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    if device.type != "cpu":
        return None
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
