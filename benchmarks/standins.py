"""What the benchmarks share: the tests' stand-in weight helper (tests/standin_weights.py: exact architectures
under the real file names, calibrated so a frame gives a realistic few detections), and the CPU line every
benchmark prints beside its timings. The benchmarks import this as `standins`: they run as scripts from
benchmarks/."""

from __future__ import annotations

import importlib.util
import sys
import time
from collections.abc import Callable, Sequence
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

    from handover_cli.devices import cpu_capability

    return f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU {cpu_capability().line()}"


def detection_counts(records) -> str:
    """What the calibrated stand-ins let through, per frame: `objects [2, 3], people [2], faces [1]` (the distinct
    counts seen over `records`, FrameRecords)."""
    found = [
        (
            len(r.object_detection.pred_boxes),
            len(r.keypoint_detection.pred_boxes),
            len(r.head_pose_estimation.predictions),
        )
        for r in records
    ]
    return ", ".join(f"{name} {sorted({c[i] for c in found})}" for i, name in enumerate(("objects", "people", "faces")))


class Camera:
    """`frames` (repeated) as a 30-fps camera for `seconds`: read blocks until the next frame is due, then hands
    it over (through `decode`, when given: a camera or a video file decodes each frame), then the source ends."""

    label, name, kind, paced = "benchmark camera", "bench", "file", True

    def __init__(self, frames: Sequence, seconds: float, fps: float = 30.0, decode: Callable | None = None):
        self.frames, self.fps, self.count, self.decode = frames, fps, int(seconds * fps), decode
        self.index, self.started = 0, None

    def read(self):
        self.started = time.monotonic() if self.started is None else self.started
        if self.index >= self.count:
            return None
        time.sleep(max(0.0, self.started + self.index / self.fps - time.monotonic()))
        frame = self.frames[self.index % len(self.frames)]
        self.index += 1
        return self.decode(frame) if self.decode is not None else frame

    def close(self) -> None:
        pass
