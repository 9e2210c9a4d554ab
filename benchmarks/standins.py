"""The tests' stand-in weight writer (tests/standin_weights.py), for the benchmarks that run the real perception
code without pretrained weights. The benchmarks import this as `standins`: they run as scripts from benchmarks/."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_standin_helper() -> ModuleType:
    spec = importlib.util.spec_from_file_location("standin_weights", ROOT / "tests" / "standin_weights.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module
