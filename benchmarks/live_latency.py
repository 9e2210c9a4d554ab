"""Latency of the live path (`predict --camera/--source`) per `--profile`: a 30-fps source played in real time
for 20 s through the real perception modules.

Stand-in weights (random, the exact architectures; see tests/standin_weights.py) are written to a temporary
TORCH_HOME, so the numbers are the models' compute, not their accuracy; the classifier is a constant stand-in
(a trained MLP costs microseconds next to the detectors). Frames are 640x480 (the astronaut fixture pasted on
noise when present). Target: p95 latency <= 1.5 x the mean per-frame compute time (no queue build-up).

    .venv/bin/python benchmarks/live_latency.py [--seconds 20] [--profile accurate --profile fast]

One line per profile: `profile P: compute X s/frame, processed F fps, dropped D%, latency mean M s, p95 Q s
(p95/compute R)`.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import torch
from standins import load_standin_helper

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ASTRONAUT = ROOT.parent / "shared" / "fixtures" / "astronaut.png"

from handover_cli.live.pipeline import PROFILES, LiveOptions, run_live  # noqa: E402
from handover_cli.stages.extract import detect_frame, load_modules  # noqa: E402
from handover_cli.stages.extract_config import ExtractConfig  # noqa: E402
from handover_cli.stages.predict import PredictConfig, PredictSession  # noqa: E402


class Camera30:
    """A camera at `fps`: read blocks until the next frame is due, for `seconds`, then the source ends."""

    label, name, kind, paced = "benchmark camera", "bench", "file", True

    def __init__(self, image: np.ndarray, seconds: float, fps: float = 30.0):
        self.image, self.fps, self.count = image, fps, int(seconds * fps)
        self.index, self.started = 0, None

    def read(self):
        self.started = time.monotonic() if self.started is None else self.started
        if self.index >= self.count:
            return None
        time.sleep(max(0.0, self.started + self.index / self.fps - time.monotonic()))
        self.index += 1
        return self.image

    def close(self) -> None:
        pass


class ConstantModel:
    config = SimpleNamespace(threshold=0.5, method="mlp", context=0)

    def predict_proba(self, records):
        return np.full(len(records), 0.25, dtype=np.float32)


def frame_image() -> np.ndarray:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    if ASTRONAUT.exists():
        astronaut = cv2.resize(cv2.imread(str(ASTRONAUT)), (320, 320))
        image[80:400, 160:480] = astronaut
    return image


def measure(profile: str, seconds: float, device: str) -> str:
    config = ExtractConfig(device=device, precision="auto", **PROFILES[profile])
    modules = load_modules(config)
    image = frame_image()
    computed: list[float] = []

    def perceive(record, rgb):
        started = time.perf_counter()
        record = detect_frame(record, rgb, modules)
        computed.append(time.perf_counter() - started)
        return record

    for _ in range(2):  # warm-up: first calls allocate and tune kernels
        perceive(_record(), cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    computed.clear()
    session = PredictSession(ConstantModel(), PredictConfig(model=Path("."), features=False), io.StringIO(), None)
    source = Camera30(image, seconds)
    summary = run_live(source, session, perceive, LiveOptions(stall_timeout=30))
    compute = float(np.mean(computed))
    fps = summary.processed / seconds
    return (
        f"profile {profile} ({device}): compute {compute:.3f} s/frame, processed {fps:.2f} fps, "
        f"dropped {100 * summary.dropped / max(1, source.count):.1f}%, latency mean {summary.mean_latency:.3f} s, "
        f"p95 {summary.p95_latency:.3f} s (p95/compute {summary.p95_latency / compute:.2f})"
    )


def _record():
    from handover_cli.schemas import FrameRecord

    return FrameRecord(video_name="warm-up", frame=0, width=640, height=480)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--profile", action="append", choices=sorted(PROFILES))
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    standin = load_standin_helper()
    with tempfile.TemporaryDirectory() as home:
        weights = standin.write_standin_weights(Path(home))
        os.environ["TORCH_HOME"] = str(weights.torch_home)
        os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(weights.hopenet)
        print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, 30-fps source for {args.seconds:g} s")
        for profile in args.profile or ["accurate", "fast"]:
            print(measure(profile, args.seconds, args.device), flush=True)


if __name__ == "__main__":
    main()
