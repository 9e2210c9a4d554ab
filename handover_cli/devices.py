"""The one place a `--device` value becomes a torch device, the one type every config gives it, and what the CPU
offers torch (`cpu_features`: the instruction sets in use and native bf16, for `--precision auto` and benchmarks)."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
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


# --- what the CPU offers torch --------------------------------------------------------------------

# oneDNN ISA names (ONEDNN_MAX_CPU_ISA) at which its bf16 convolutions and matrix units are native.
_ONEDNN_BF16 = (
    "AVX512_CORE_BF16",
    "AVX512_CORE_FP16",
    "AVX512_CORE_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512_AMX",
    "AVX10_1_512_AMX_FP16",
    "AVX10_2_512_AMX_2",
    "DEFAULT",
    "ALL",
)


@dataclass(frozen=True)
class CpuFeatures:
    """The instruction sets torch's CPU kernels use here (`capability`: torch's own dispatch, which
    ATEN_CPU_CAPABILITY can lower), the bf16 units the hardware has, and a oneDNN limit (ONEDNN_MAX_CPU_ISA)."""

    capability: str
    amx_bf16: bool
    avx512_bf16: bool
    onednn_limit: str | None

    @property
    def fast_bf16(self) -> bool:
        """Native bf16 that torch will use: the units exist and neither ATEN_CPU_CAPABILITY nor
        ONEDNN_MAX_CPU_ISA keeps torch below them."""
        native = self.amx_bf16 or self.avx512_bf16
        onednn = self.onednn_limit is None or self.onednn_limit.upper() in _ONEDNN_BF16
        return native and self.capability.startswith("AVX512") and onednn

    def line(self) -> str:
        """One line for benchmarks and `--precision auto`, e.g. `AVX512 with AMX-BF16` or `AVX2 (limited by ...)`."""
        units = [name for name, has in (("AMX-BF16", self.amx_bf16), ("AVX512-BF16", self.avx512_bf16)) if has]
        limits = [f"{name}={value}" for name, value in _limits(self.onednn_limit) if value]
        if limits:
            held = f"; the hardware has {', '.join(units)}" if units else ""
            return f"{self.capability} (limited by {', '.join(limits)}{held})"
        return f"{self.capability} with {', '.join(units)}" if units else f"{self.capability} (no native bf16)"


def _limits(onednn_limit: str | None) -> list[tuple[str, str | None]]:
    return [("ATEN_CPU_CAPABILITY", os.environ.get("ATEN_CPU_CAPABILITY")), ("ONEDNN_MAX_CPU_ISA", onednn_limit)]


def cpu_features() -> CpuFeatures:
    import torch  # here, so that the configs' schemas load without torch

    found = torch.cpu.get_capabilities() if hasattr(torch.cpu, "get_capabilities") else {}
    flags = set(found) if found else set(_cpuinfo_flags())
    return CpuFeatures(
        capability=torch.backends.cpu.get_cpu_capability(),
        amx_bf16=bool(found.get("amx_bf16")) if found else "amx_bf16" in flags,
        avx512_bf16=bool(found.get("avx512_bf16")) if found else "avx512_bf16" in flags,
        onednn_limit=os.environ.get("ONEDNN_MAX_CPU_ISA") or None,
    )


def _cpuinfo_flags() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return []
