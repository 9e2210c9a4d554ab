"""How long `handover eval --splits 5` takes on a synthetic store of about 2,500 frames, in one process and in one
per CPU (`--jobs`).

    .venv/bin/python benchmarks/eval_speed.py [--videos 25 --frames-per-video 100 --representation relative
                                                --split-by frame --preset default --splits 5 --jobs 1 0]

Prints, for each `--jobs`, the wall-clock seconds of the evaluation (store generation excluded) and their ratio to
the first run's, the CPU seconds of this process and its workers, and the mean accuracy (the same for any jobs).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from streams import cpu_seconds

from handover_cli.config import EvalOptions
from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.stages.evaluate import evaluate
from handover_cli.stages.evaluate_folds import available_cpus


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=25)
    parser.add_argument("--frames-per-video", type=int, default=100)
    parser.add_argument("--representation", default="relative")
    parser.add_argument("--split-by", default="frame", choices=["frame", "video", "stream"])
    parser.add_argument("--preset", default="default")
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 0], help="each a run (0: one process per CPU)")
    args = parser.parse_args()

    print(f"CPU capability {torch.backends.cpu.get_cpu_capability()}; {available_cpus()} CPUs for this process")
    with tempfile.TemporaryDirectory() as folder:
        store_path = write_store(synthetic_store(args.videos, args.frames_per_video), Path(folder) / "feats.json")
        first = None
        for jobs in args.jobs:
            wall, cpu = time.perf_counter(), cpu_seconds()
            metrics = evaluate(
                store_path,
                Path(folder) / f"run-{jobs}",
                EvalOptions(
                    representation=[args.representation],
                    split_by=args.split_by,
                    splits=args.splits,
                    preset=args.preset,
                    jobs=jobs,
                ),
                reporter=QUIET,
            )[args.split_by]
            wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
            first = first or wall
            result = metrics.results[0]
            print(
                f"eval --splits {args.splits} --split-by {args.split_by} --representation {args.representation} "
                f"--preset {args.preset} --jobs {jobs} on {args.videos * args.frames_per_video} synthetic frames: "
                f"{wall:.1f} s wall ({first / wall:.2f}x the first), {cpu:.1f} s CPU; "
                f"accuracy {result.mean.accuracy:.3f} ± {result.std.accuracy:.3f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
