"""`extract` locally and on a local Ray with 1 and 2 workers, on the same frames and the same cores.

Stand-in weights (the exact architectures, real file names; the one calibrated helper, tests/standin_weights.py)
are written to a temporary TORCH_HOME and set on the clip's first and last frames so that about 2 people and 2
apples pass (the counts seen are printed): no download is needed and the cost per frame is the real models'. By
default the `fast` profile runs, so the three runs take minutes on any CPU. The local run uses every core in one
process; Ray gets the same cores (`ray.init(num_cpus=cores)`), as one worker with all of them or
as two with half each. Ray's start is timed apart: a cluster pays it once, not per command.

    .venv/bin/python benchmarks/extract_scale.py [--frames 8] [--size 640x480] [--precision fp32]

Each result is one line: `<run>: wall S s, F frames/s, overhead +P % vs local` (overhead of wall time).
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import handover_cli  # noqa: F401 - first: it makes torch's OpenMP threads wait passively (set before torch loads)

# isort: split
import numpy as np
from PIL import Image
from standins import cpu_line, detection_counts, load_standin_helper


def make_frames(folder: Path, count: int, width: int, height: int, helper) -> tuple[Path, list[np.ndarray]]:
    """A clip of one scene, the astronaut moving 4 px a frame; and its first and last frames."""
    clip = folder / "frames" / "clip"
    clip.mkdir(parents=True)
    frames = [helper.scene(width, height, shift=4 * i) for i in range(count)]
    for i, rgb in enumerate(frames):
        Image.fromarray(rgb).save(clip / f"clip_{i:06d}.png")
    return folder / "frames", [frames[0], frames[-1]]


def line(name: str, wall: float, frames: int, local: float | None) -> str:
    overhead = "" if local is None else f", overhead {100 * (wall / local - 1):+.1f} % vs local"
    return f"{name}: wall {wall:.1f} s, {frames / wall:.2f} frames/s{overhead}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--size", default="640x480", help="frame size WxH")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--profile", default="fast", help="perception profile (fast keeps the run in minutes)")
    parser.add_argument(
        "--precision", default="fp32", help="fp32 (default): the stores must be equal, whatever the threads"
    )
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    work = Path(tempfile.mkdtemp(prefix="extract_scale_"))
    helper = load_standin_helper()
    frames, ends = make_frames(work, args.frames, width, height, helper)
    standins = helper.calibrated_standins(work / "torch_home", ends)
    os.environ["TORCH_HOME"] = str(standins.torch_home)
    os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(standins.hopenet)

    import ray

    from handover_cli.schemas import load_feature_store
    from handover_cli.stages.extract import RayOptions, extract, extract_on_ray, profile_config

    cores = os.cpu_count() or 1
    chosen = {"device": "cpu", "precision": args.precision, "batch_size": args.batch_size}
    config = profile_config({**chosen, "profile": args.profile}, chosen)
    print(f"{args.frames} frames {width}x{height}, profile {args.profile}, {cores} cores, ray {ray.__version__}")
    print(cpu_line())
    started = time.perf_counter()
    extract([frames], work / "local.json", config)
    local = time.perf_counter() - started
    print(
        line("local", local, args.frames, None)
        + f"; detections per frame: {detection_counts(load_feature_store(work / 'local.json').frames)}"
    )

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
