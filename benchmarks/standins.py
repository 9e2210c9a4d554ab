"""What the benchmarks share: the tests' stand-in weight helper (tests/standin_weights.py: exact architectures
under the real file names, calibrated so a frame gives a realistic few detections), and the CPU line every
benchmark prints beside its timings. The benchmarks import this as `standins`: they run as scripts from
benchmarks/."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load_standin_helper() -> ModuleType:
    spec = importlib.util.spec_from_file_location("standin_weights", ROOT / "tests" / "standin_weights.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def cpu_line() -> str:
    """torch, its threads and the instruction sets it uses here (AVX2, AVX-512, AMX), emulation included."""
    import torch

    from handover_cli.devices import cpu_features

    return f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU {cpu_features().line()}"
