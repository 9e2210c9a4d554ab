"""The one place a `--device` value becomes a torch device, and the one type every config gives it; the numeric
precisions (`PRECISIONS`, `resolve_precision`, `precision_line`) and what this CPU can do fast (`cpu_capability`),
which decides `--precision auto` on a CPU, which instruction-set-specific speed-ups `perception.accel` switches
on, and what benchmarks print beside their timings."""

from __future__ import annotations

import functools
import os
import platform
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, get_args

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


# --- numeric precision ---------------------------------------------------------------------------------------

PrecisionName = Literal["auto", "fp32", "bf16", "fp16"]
PRECISIONS = get_args(PrecisionName)[1:]  # what `auto` resolves to: fp32, bf16, fp16
PRECISION_NAMES = "|".join(get_args(PrecisionName))


def resolve_precision(requested: str, device: torch.device) -> str:
    """`auto`: fp16 on CUDA, bf16 on CPUs with native bf16, else fp32 (see docs/perception.md, "Precision")."""
    if requested == "auto":
        if device.type == "cuda":
            return "fp16"
        if device.type == "cpu" and cpu_capability().native_bf16:
            return "bf16"
        return "fp32"
    if requested == "fp16" and device.type == "cpu":
        raise InputError("--precision fp16 is for GPUs; on the CPU use bf16 (fast on CPUs with AMX) or fp32")
    return requested


def precision_line(requested: str, precision: str, device: torch.device) -> str:
    """What the models run in and, on the CPU, what the CPU offers, e.g. `bf16 (auto: CPU AVX512 with AMX-BF16)`."""
    if device.type != "cpu":
        return f"{precision} ({requested})" if requested == "auto" else precision
    return f"{precision} ({requested + ': ' if requested == 'auto' else ''}CPU {cpu_capability().line()})"


# --- what this CPU runs fast -----------------------------------------------------------------------------------

# oneDNN's ISA names (ONEDNN_MAX_CPU_ISA, or the older DNNL_MAX_CPU_ISA) that still include bf16 dot products.
_ONEDNN_BF16_ISAS = frozenset(
    {
        "AVX512_CORE_BF16",
        "AVX10_1_512",
        "AVX512_CORE_FP16",
        "AVX10_1_512_AMX",
        "AVX512_CORE_AMX",
        "AVX10_1_512_AMX_FP16",
        "AVX512_CORE_AMX_FP16",
        "ALL",
        "DEFAULT",
    }
)


CPUINFO = Path("/proc/cpuinfo")  # the flags where torch cannot list them (Linux)


@dataclass(frozen=True)
class CpuCapability:
    """What the CPU offers torch: `machine` (x86_64, aarch64, arm64), `kernels` (the instruction set of ATen's
    vectorised kernels, `torch.backends.cpu.get_cpu_capability()`: AVX512, AVX2, DEFAULT, SVE256, ...) and
    `native_bf16` (bf16 matrix instructions, AMX-BF16 or AVX512-BF16, that oneDNN may use: bf16 runs several times
    faster than fp32 there, and slower than fp32 everywhere else); `bf16_units`, the ones the hardware has, and
    `limits`, the caps set in the environment (`ONEDNN_MAX_CPU_ISA=AVX2`), say why."""

    machine: str
    kernels: str
    native_bf16: bool
    bf16_units: tuple[str, ...] = ()
    limits: tuple[str, ...] = ()

    def describe(self) -> str:
        bf16 = "native bf16" if self.native_bf16 else "no native bf16"
        return f"{self.machine} CPU, {self.kernels} kernels, {bf16}"

    def line(self) -> str:
        """One line for benchmarks and `--precision auto`: `AVX512 with AMX-BF16, AVX512-BF16`,
        `AVX2 (no native bf16)`, or `AVX512 (limited by ONEDNN_MAX_CPU_ISA=AVX2; the hardware has AMX-BF16)`."""
        if self.limits:
            held = f"; the hardware has {', '.join(self.bf16_units)}" if self.bf16_units else ""
            return f"{self.kernels} (limited by {', '.join(self.limits)}{held})"
        if self.bf16_units:
            return f"{self.kernels} with {', '.join(self.bf16_units)}"
        return f"{self.kernels} (no native bf16)"


@functools.cache
def cpu_capability() -> CpuCapability:
    """This CPU's capability, checked at run time once per process. The hardware flags come from torch
    (`torch.cpu.get_capabilities`, else /proc/cpuinfo); a cap set in the environment before torch loaded counts
    too (`ATEN_CPU_CAPABILITY` shows in `kernels`, `ONEDNN_MAX_CPU_ISA` below AVX512_CORE_BF16 means no native
    bf16), so a capped AVX-512 machine behaves as the CPU it imitates."""
    import torch

    flags = _cpu_flags(torch)
    cap = (os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or "DEFAULT").strip().upper()
    native = bool(flags & {"amx_bf16", "avx512_bf16"}) and cap in _ONEDNN_BF16_ISAS
    units = tuple(name for flag, name in (("amx_bf16", "AMX-BF16"), ("avx512_bf16", "AVX512-BF16")) if flag in flags)
    limits = tuple(
        f"{name}={os.environ[name]}"
        for name in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")
        if os.environ.get(name)
    )
    kernels = torch.backends.cpu.get_cpu_capability()
    return CpuCapability(platform.machine() or "unknown", kernels, native, units, limits)


def _cpu_flags(torch) -> set[str]:
    capabilities = getattr(torch.cpu, "get_capabilities", None)
    if capabilities is not None:
        return {name for name, value in capabilities().items() if value is True}
    try:
        return set(CPUINFO.read_text().split())
    except OSError:
        return set()
