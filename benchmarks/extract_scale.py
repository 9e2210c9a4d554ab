"""`extract` locally and on a local Ray with 1 and 2 workers, on the same frames and the same cores.

Stand-in weights (random, the exact architectures; tests/standin_weights.py) are written to a temporary
TORCH_HOME, so no download is needed and the cost per frame is the real models'. The local run uses every
core in one process; Ray gets the same cores (`ray.init(num_cpus=cores)`), as one worker with all of them or
as two with half each. Ray's start is timed apart: a cluster pays it once, not per command.

    PYTHONPATH=. .venv/bin/python benchmarks/extract_scale.py [--frames 24] [--size 640x480]

Each result is one line: `<run>: wall S s, F frames/s, overhead +P % vs local` (overhead of wall time).
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image
from standins import load_standin_helper


def make_frames(folder: Path, count: int, width: int, height: int) -> Path:
    clip = folder / "frames" / "clip"
    clip.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        pixels = rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8)
        Image.fromarray(pixels).resize((width, height)).save(clip / f"clip_{i:06d}.png")
    return folder / "frames"


def line(name: str, wall: float, frames: int, local: float | None) -> str:
    overhead = "" if local is None else f", overhead {100 * (wall / local - 1):+.1f} % vs local"
    return f"{name}: wall {wall:.1f} s, {frames / wall:.2f} frames/s{overhead}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", default="640x480", help="frame size WxH")
    parser.add_argument("--batch-size", type=int, default=4)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    work = Path(tempfile.mkdtemp(prefix="extract_scale_"))
    standins = load_standin_helper().write_standin_weights(work / "torch_home")
    os.environ["TORCH_HOME"] = str(standins.torch_home)
    os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(standins.hopenet)
    frames = make_frames(work, args.frames, width, height)

    import ray
    import torch

    from handover_cli.schemas import load_feature_store
    from handover_cli.stages.extract import extract
    from handover_cli.stages.extract_config import ExtractConfig
    from handover_cli.stages.extract_ray import RayOptions, extract_on_ray

    cores = os.cpu_count() or 1
    config = ExtractConfig(device="cpu", precision="fp32", batch_size=args.batch_size)
    print(f"{args.frames} frames {width}x{height}, {cores} cores, torch {torch.__version__}, ray {ray.__version__}")
    started = time.perf_counter()
    extract([frames], work / "local.json", config)
    local = time.perf_counter() - started
    print(line("local", local, args.frames, None))

    started = time.perf_counter()
    ray.init(num_cpus=cores, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    print(f"ray start: {time.perf_counter() - started:.1f} s (once per cluster, not counted below)")
    expected = load_feature_store(work / "local.json").frames
    for workers in (1, 2):
        output = work / f"ray{workers}.json"
        started = time.perf_counter()
        extract_on_ray([frames], output, config, RayOptions(workers=workers))
        wall = time.perf_counter() - started
        same = load_feature_store(output).frames == expected
        name = f"ray {workers} worker{'s' if workers > 1 else ''}"
        print(line(name, wall, args.frames, local) + f", same store: {same}")
    ray.shutdown()


if __name__ == "__main__":
    main()
