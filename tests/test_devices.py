import pytest
import torch

from handover_cli.devices import resolve_device
from handover_cli.errors import InputError
from handover_cli.learning import image_methods
from handover_cli.schemas import TrainConfig
from handover_cli.stages.extract_config import extract_config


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
