"""Latency of the live path (`predict --camera/--source`) per `--profile`: a 30-fps source played in real time
for 20 s through the real perception modules.

Stand-in weights (the exact architectures, real file names) come from the one calibrated helper
(tests/standin_weights.py), set on the frame so that about 2 people and 2 apples pass (the counts seen are
printed), so the numbers are the models' compute, not their accuracy; the classifier is a constant stand-in (a
trained model costs a millisecond next to the detectors; benchmarks/profiles.py times a real one). The frame is
640x480 (the astronaut fixture pasted in). Target: p95 latency <= 1.5 x the mean per-frame compute time (no queue
build-up). The CPU line says what torch used (AVX2, AVX-512, AMX).

    .venv/bin/python benchmarks/live_latency.py [--seconds 20] [--profile realtime --profile fast]

One line per profile: `profile P: compute X s/frame, processed F fps, dropped D%, latency mean M s, p95 Q s
(p95/compute R); detections per frame: objects O, people P, faces F`.
"""

from __future__ import annotations

import argparse
import io
import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import handover_cli  # noqa: F401 - first: it makes torch's OpenMP threads wait passively (set before torch loads)

# isort: split
import cv2
import numpy as np
import torch
from standins import Camera, cpu_line, detection_counts, load_standin_helper

from handover_cli.config import PredictConfig
from handover_cli.perception.profiles import PROFILES
from handover_cli.session.classify import PredictSession
from handover_cli.stages.extract import detect_frame, load_modules, profile_config
from handover_cli.stages.live.pipeline import LiveOptions, run_live


class ConstantModel:
    config = SimpleNamespace(threshold=0.5, method="mlp", context=0)

    def predict_proba(self, records):
        return np.full(len(records), 0.25, dtype=np.float32)


def measure(profile: str, seconds: float, device: str, rgb: np.ndarray) -> str:
    config = profile_config({"profile": profile, "device": device, "precision": "auto"}, ())
    modules = load_modules(config)
    image = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    computed: list[float] = []
    records: list = []

    def perceive(record, rgb):
        started = time.perf_counter()
        record = detect_frame(record, rgb, modules)
        computed.append(time.perf_counter() - started)
        records.append(record)
        return record

    for _ in range(2):  # warm-up: first calls allocate and tune kernels
        perceive(_record(), rgb)
    computed.clear()
    records.clear()
    session = PredictSession(ConstantModel(), PredictConfig(model=Path("."), features=False), io.StringIO(), None)
    source = Camera([image], seconds)
    summary = run_live(source, session, perceive, LiveOptions(stall_timeout=30))
    compute = float(np.mean(computed))
    fps = summary.processed / seconds
    return (
        f"profile {profile} ({device}): compute {compute:.3f} s/frame, processed {fps:.2f} fps, "
        f"dropped {100 * summary.dropped / max(1, source.count):.1f}%, latency mean {summary.mean_latency:.3f} s, "
        f"p95 {summary.p95_latency:.3f} s (p95/compute {summary.p95_latency / compute:.2f}); detections per frame: "
        + detection_counts(records)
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
    helper = load_standin_helper()
    rgb = helper.scene()
    with tempfile.TemporaryDirectory() as home:
        started = time.perf_counter()
        weights = helper.calibrated_standins(Path(home), [rgb])
        os.environ["TORCH_HOME"] = str(weights.torch_home)
        os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(weights.hopenet)
        print(f"{cpu_line()}; stand-ins calibrated in {time.perf_counter() - started:.1f} s")
        print(f"30-fps source for {args.seconds:g} s")
        for profile in args.profile or list(PROFILES):
            print(measure(profile, args.seconds, args.device, rgb), flush=True)


if __name__ == "__main__":
    main()
