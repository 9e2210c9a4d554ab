"""Every perception profile end to end, side by side, in one run: `accurate`, `fast`, `realtime` and `yolo`.

Per profile, on the same 640x480 clip (JPEG frames of one scene, the astronaut moving 4 px a frame), one frame at a
time as `predict` and the live loop run them: seconds per frame by stage (JPEG decode, object, keypoints, head
pose, features + classifier), end-to-end frames per second, detections per frame; then the live loop
(`predict --source clip --realtime`'s: the newest frame of a 30-fps source) for `--live-seconds`, its processed
fps and latency p50 / p95. Stand-in weights (the exact architectures, real file names) are calibrated on the
clip so that about 2 people and 2 apples pass per frame (tests/standin_weights.py; the counts seen are printed);
MTCNN has its real weights and finds the astronaut's face; realtime's MediaPipe BlazePose has its real weights (inside
its wheel) and finds the astronaut; yolo runs where the optional ultralytics package is installed (its stand-ins are
written only then). The classifier is a real `hgb` model trained on a synthetic store. A slow profile measures
fewer frames (`--budget` seconds each, at least 2 frames).

    .venv/bin/python benchmarks/profiles.py [--frames 20] [--live-seconds 10] [--profile realtime ...]
    ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 .venv/bin/python benchmarks/profiles.py   # an AVX2-only CPU

The last line reads `realtime F fps, p95 L s` (end to end; when realtime is among the profiles).
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import handover_cli  # noqa: F401 - first: it makes torch's OpenMP threads wait passively (set before torch loads)

# isort: split
import cv2
import numpy as np
import torch
from standins import Camera, cpu_line, load_standin_helper

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from handover_cli.config import LiveOptions, PredictConfig, TrainConfig  # noqa: E402
from handover_cli.console import QUIET  # noqa: E402
from handover_cli.dev.synthetic import synthetic_store, write_store  # noqa: E402
from handover_cli.devices import resolve_precision  # noqa: E402
from handover_cli.perception.profiles import PROFILES  # noqa: E402
from handover_cli.schemas import FrameRecord  # noqa: E402
from handover_cli.session.classify import PredictSession, load_model  # noqa: E402
from handover_cli.stages.extract import load_modules, profile_config  # noqa: E402
from handover_cli.stages.live.pipeline import run_live  # noqa: E402
from handover_cli.stages.train import train  # noqa: E402

STAGES = ("decode", "object", "keypoints", "headpose", "classify")


def clip(count: int, helper) -> list[bytes]:
    """The clip's frames as JPEG bytes (what a camera or a video file hands over before decoding)."""
    frames = []
    for i in range(count):
        rgb = helper.scene(shift=4 * i)
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        frames.append(data.tobytes())
    return frames


def decode(data: bytes) -> np.ndarray:
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


class Stages:
    """One frame through the loaded modules and the classifier, each stage timed."""

    def __init__(self, modules: dict, session: PredictSession):
        self.modules, self.session = modules, session
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self.counts: list[tuple[int, int, int]] = []

    def timed(self, stage: str, func, *args):
        started = time.perf_counter()
        result = func(*args)
        self.seconds[stage] += time.perf_counter() - started
        return result

    def perceive(self, record: FrameRecord, rgb: np.ndarray) -> FrameRecord:
        from handover_cli.stages.extract import detect_frame

        timed = {role: _Timed(self, role, module) for role, module in self.modules.items()}
        record = detect_frame(record, rgb, timed)
        self.counts.append(
            (
                len(record.object_detection.pred_boxes),
                len(record.keypoint_detection.pred_boxes),
                len(record.head_pose_estimation.predictions),
            )
        )
        return record

    def frame(self, index: int, data: bytes) -> None:
        rgb = self.timed("decode", decode, data)
        record = FrameRecord(video_name="bench", frame=index, width=rgb.shape[1], height=rgb.shape[0])
        record = self.perceive(record, rgb)
        self.timed("classify", self.session.classify_next, record, True)

    def reset(self) -> None:
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self.counts.clear()


class _Timed:
    """A module whose calls add to its stage's time (head pose from keypoints included)."""

    def __init__(self, stages: Stages, role: str, module):
        self.stages, self.role, self.module = stages, role, module
        self.reads_keypoints = getattr(module, "reads_keypoints", False)

    def __call__(self, images):
        return self.stages.timed(self.role, self.module, images)

    def from_keypoints(self, people):
        return self.stages.timed(self.role, self.module.from_keypoints, people)


def classifier(work: Path) -> Path:
    """A real feature model (the default method, hgb on geometry) trained on a small synthetic store."""
    store = write_store(synthetic_store(6, 40, seed=0), work / "synthetic.json")
    train(store, work / "run", TrainConfig(method="hgb", representation="geometry"), QUIET)
    return work / "run"


def _session(run_dir: Path) -> PredictSession:
    predictor, trained = load_model(run_dir)
    return PredictSession(predictor, PredictConfig(model=run_dir, features=False), io.StringIO(), None, trained=trained)


def measure(profile: str, frames: list[bytes], run_dir: Path, args: argparse.Namespace) -> dict:
    config = profile_config({"profile": profile, "device": "cpu", "precision": "auto"}, ())
    loaded = time.perf_counter()
    modules = load_modules(config)
    loaded = time.perf_counter() - loaded
    session = _session(run_dir)
    stages = Stages(modules, session)
    started = time.perf_counter()
    stages.frame(0, frames[0])  # warm-up: first calls allocate and tune kernels
    warm = time.perf_counter() - started
    count = max(2, min(len(frames) - 1, int(args.budget / max(warm, 1e-3))))
    stages.reset()
    started, cpu = time.perf_counter(), time.process_time()
    for index in range(1, count + 1):
        stages.frame(index, frames[index])
    seconds, cpu = time.perf_counter() - started, time.process_time() - cpu
    per_stage = {stage: total / count for stage, total in stages.seconds.items()}
    counts = np.array(stages.counts)
    live_seconds = max(args.live_seconds, min(3 * seconds / count, args.budget))
    live = _session(run_dir)
    camera = Camera(frames, live_seconds, decode=lambda data: cv2.imdecode(np.frombuffer(data, np.uint8), 1))
    summary = run_live(camera, live, stages.perceive, LiveOptions(stall_timeout=60))
    latencies = np.array(summary.latencies) if summary.latencies else np.zeros(1)
    return {
        "profile": profile,
        "precision": resolve_precision(config.precision, torch.device("cpu")),
        "models": ", ".join(info.name for module in modules.values() for info in module.models()),
        "load_s": loaded,
        "frames": count,
        "stages": per_stage,
        "frame_s": seconds / count,
        "cpu_s": cpu / count,
        "fps": count / seconds,
        "counts": counts,
        "live_fps": summary.processed / live_seconds,
        "live_frames": summary.processed,
        "p50": float(np.percentile(latencies, 50)),
        "p95": float(np.percentile(latencies, 95)),
    }


def report(result: dict) -> str:
    stages = " | ".join(f"{result['stages'][stage]:.3f}" for stage in STAGES)
    objects, people, faces = (result["counts"][:, i] for i in range(3))

    def span(values):
        return f"{values.mean():.1f} ({values.min()}-{values.max()})"

    return (
        f"| {result['profile']} | {result['precision']} | {stages} | {result['frame_s']:.3f} | {result['cpu_s']:.3f} "
        f"| {result['fps']:.2f} "
        f"| {result['live_fps']:.2f} | {result['p50']:.3f} | {result['p95']:.3f} | {span(objects)} | {span(people)} "
        f"| {span(faces)} | {result['frames']} + {result['live_frames']} live |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="clip length (frames measured, at most)")
    parser.add_argument("--live-seconds", type=float, default=10.0)
    parser.add_argument("--budget", type=float, default=40.0, help="seconds of frames per profile, about")
    parser.add_argument("--profile", action="append", choices=list(PROFILES))
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    began = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="profiles_"))
    try:
        helper = load_standin_helper()
        frames = clip(args.frames + 1, helper)
        print(cpu_line(), flush=True)
        started = time.perf_counter()
        standins = helper.calibrated_standins(work / "torch_home", [decode(frame) for frame in frames])
        os.environ["TORCH_HOME"] = str(standins.torch_home)
        os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(standins.hopenet)
        print(f"stand-ins written and calibrated in {time.perf_counter() - started:.1f} s", flush=True)
        run_dir = classifier(work)
        results = []
        chosen = args.profile or [name for name in PROFILES if name != "yolo" or "yolo11n" in standins.files]
        for profile in chosen:
            results.append(measure(profile, frames, run_dir, args))
            print(f"{profile}: {results[-1]['models']} (loaded in {results[-1]['load_s']:.1f} s)", flush=True)
        print(
            "\n| profile | precision | s/frame: " + " | ".join(STAGES) + " | s/frame end to end | CPU s/frame | fps "
            "| live fps | latency p50 s | p95 s | objects/frame | people/frame | faces/frame | frames |"
        )
        print("|" + " --- |" * (len(STAGES) + 13))
        for result in results:
            print(report(result))
        print(f"\nwhole benchmark {time.perf_counter() - began:.0f} s")
        realtime = next((r for r in results if r["profile"] == "realtime"), None)
        if realtime is not None:
            print(f"realtime {realtime['fps']:.2f} fps, p95 {realtime['p95']:.3f} s")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
