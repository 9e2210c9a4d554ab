"""The device resolver, the precisions and `cpu_capability`, the one check of what this CPU runs fast."""

import platform

import pytest
import torch

from handover_cli import devices
from handover_cli.devices import CpuCapability, cpu_capability, resolve_device, resolve_precision
from handover_cli.errors import InputError
from handover_cli.learning import image_methods
from handover_cli.schemas import TrainConfig
from handover_cli.stages.extract import extract_config


def test_cpu_and_auto_without_accelerators(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")


def test_a_numbered_gpu_when_cuda_is_there(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(InputError) as err:
        resolve_device("cuda:2")
    assert str(err.value) == "--device cuda:2: torch sees 2 GPU(s), cuda:0 to cuda:1; pick one"


def test_extract_takes_a_numbered_gpu_and_refuses_a_bad_name():
    assert extract_config(device="cuda:1").device == "cuda:1"
    with pytest.raises(InputError) as err:
        extract_config(device="gpu")
    assert str(err.value) == "device 'gpu': use auto, cpu, cuda, cuda:N or mps"


def test_the_image_baselines_auto_picks_mps(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: True)
    assert image_methods._device(TrainConfig()) == torch.device("mps")
    assert image_methods._device(TrainConfig(device="auto")) == torch.device("mps")
    assert image_methods._device(TrainConfig(device="cpu")) == torch.device("cpu")


@pytest.mark.parametrize(
    "name,message",
    [
        ("tpu", "unknown device 'tpu'; use auto, cpu, cuda, cuda:N or mps"),
        ("cpu:0", "unknown device 'cpu:0'; use auto, cpu, cuda, cuda:N or mps"),
        ("cuda:x", "unknown device 'cuda:x'; use auto, cpu, cuda, cuda:N or mps"),
        ("cuda:0", "--device cuda:0: no CUDA device is available to torch; use --device cpu (or auto)"),
    ],
)
def test_bad_or_absent_devices_are_one_line(monkeypatch, name, message):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(InputError) as err:
        resolve_device(name)
    assert str(err.value) == message


# --- precision, and what the CPU runs fast ---------------------------------------------------------------------


def test_precision_auto_follows_the_cpu_capability(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(devices, "cpu_capability", lambda: CpuCapability("x86_64", "AVX512", native_bf16=True))
    assert resolve_precision("auto", cpu) == "bf16"
    assert resolve_precision("auto", torch.device("cuda")) == "fp16"
    monkeypatch.setattr(devices, "cpu_capability", lambda: CpuCapability("x86_64", "AVX2", native_bf16=False))
    assert resolve_precision("auto", cpu) == "fp32"
    assert resolve_precision("bf16", cpu) == "bf16"
    with pytest.raises(InputError) as err:
        resolve_precision("fp16", cpu)
    assert str(err.value) == "--precision fp16 is for GPUs; on the CPU use bf16 (fast on CPUs with AMX) or fp32"


AMX_FLAGS = {"avx2": True, "avx512_f": True, "avx512_bf16": True, "amx_bf16": True, "num_sockets": 1}


@pytest.mark.parametrize(
    ("flags", "cap", "native"),
    [
        (AMX_FLAGS, None, True),
        ({**AMX_FLAGS, "amx_bf16": False}, None, True),  # AVX512-BF16 without AMX (Zen 4, Cooper Lake)
        ({"avx2": True, "fma3": True}, None, False),  # AVX2 only (Zen 2/3, older Intel)
        (AMX_FLAGS, "AVX2", False),  # an AMX machine imitating an AVX2-only one
        (AMX_FLAGS, "avx512_core", False),  # AVX-512 without its bf16 instructions
        (AMX_FLAGS, "AVX512_CORE_AMX", True),
    ],
)
def test_native_bf16_needs_the_instructions_and_no_cap_below_them(monkeypatch, flags, cap, native):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: flags)
    monkeypatch.delenv("DNNL_MAX_CPU_ISA", raising=False)
    if cap is None:
        monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    else:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
    found = cpu_capability.__wrapped__()
    assert found.native_bf16 is native
    kernels = torch.backends.cpu.get_cpu_capability()
    bf16 = "native bf16" if native else "no native bf16"
    assert found.describe() == f"{platform.machine()} CPU, {kernels} kernels, {bf16}"


def test_without_torchs_capability_list_the_cpu_flags_are_read(monkeypatch, tmp_path):
    monkeypatch.delattr(torch.cpu, "get_capabilities")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    monkeypatch.delenv("DNNL_MAX_CPU_ISA", raising=False)
    cpuinfo = tmp_path / "cpuinfo"
    monkeypatch.setattr(devices, "CPUINFO", cpuinfo)
    cpuinfo.write_text("flags\t\t: fpu avx2 avx512f avx512_bf16\n")
    assert cpu_capability.__wrapped__().native_bf16 is True
    cpuinfo.write_text("flags\t\t: fpu avx2\n")
    assert cpu_capability.__wrapped__().native_bf16 is False
    cpuinfo.unlink()  # not Linux
    assert cpu_capability.__wrapped__().native_bf16 is False
