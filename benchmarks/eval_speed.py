"""How long `handover eval --splits 5` takes on a synthetic store of about 2,500 frames.

    .venv/bin/python benchmarks/eval_speed.py [--videos 25 --frames-per-video 100 --representation relative
                                                --split-by frame --preset default --splits 5]

Prints the wall-clock and CPU seconds of the evaluation (store generation excluded) and the mean accuracy.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.stages.evaluate import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=25)
    parser.add_argument("--frames-per-video", type=int, default=100)
    parser.add_argument("--representation", default="relative")
    parser.add_argument("--split-by", default="frame", choices=["frame", "video"])
    parser.add_argument("--preset", default="default")
    parser.add_argument("--splits", type=int, default=5)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as folder:
        store_path = write_store(synthetic_store(args.videos, args.frames_per_video), Path(folder) / "feats.json")
        wall, cpu = time.perf_counter(), time.process_time()
        metrics = evaluate(
            store_path,
            Path(folder) / "run",
            representations=[args.representation],
            split_by=args.split_by,
            n_splits=args.splits,
            preset=args.preset,
            reporter=QUIET,
        )[args.split_by]
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    result = metrics.results[0]
    frames = args.videos * args.frames_per_video
    print(
        f"eval --splits {args.splits} --split-by {args.split_by} --representation {args.representation} "
        f"--preset {args.preset} on {frames} synthetic frames: {wall:.1f} s wall, {cpu:.1f} s CPU "
        f"(torch threads for fitting: 1; machine cores: {torch.get_num_threads()}); "
        f"accuracy {result.mean.accuracy:.3f} ± {result.std.accuracy:.3f}"
    )


if __name__ == "__main__":
    main()
