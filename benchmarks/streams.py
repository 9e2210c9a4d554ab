"""The stream table (`handover eval --split-by stream`) on the authors' released store (kwan2020) for the decision
variants: the defaults, per frame, each rule, windows in frames and in seconds; with the time of each cell.

    .venv/bin/python benchmarks/streams.py [--store PATH] [--splits 5] [--seed 0] [--only LABEL ...]

--store defaults to datasets/kwan2020/post_processing.json, else ../shared/datasets/kwan2020/post_processing.json
(`handover datasets fetch kwan2020` downloads it). Each cell is one `evaluate` by stream: 5 by-video
folds, each fold's test videos spliced into every negative → positive and positive → negative pair and classified
through `PredictSession`, as `predict` and live do. A variant's options are `eval`'s (`--window`, `--smoothing` and the
rule's flags: the decision each fold's model carries). The by-video column is the same fits' frame scores (pooled,
rule scoring). Prints a markdown table on stdout.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

from handover_cli.config import EvalOptions, SmoothingConfig
from handover_cli.console import QUIET
from handover_cli.learning.temporal import describe
from handover_cli.stages.evaluate import evaluate

STORES = [Path("datasets/kwan2020/post_processing.json"), Path("../shared/datasets/kwan2020/post_processing.json")]

# label -> evaluate's overrides (what `eval` options set: the window, the rule each fold's model carries, ...)
VARIANTS: dict[str, dict] = {
    "defaults": {},
    "--window 1 --smoothing none (per frame)": {"window": 1, "smoothing": {}},
    "--window 1.5s --smoothing none": {"window": "1.5s", "smoothing": {}},
    "--window 40 --smoothing none (13 s)": {"window": 40, "smoothing": {}},
    "--window 1 --smoothing ema --ema-tau 1": {"window": 1, "smoothing": {"method": "ema", "ema_tau": 1.0}},
    "--window 1 --smoothing hysteresis": {"window": 1, "smoothing": {"method": "hysteresis"}},
    "--window 1.5s --smoothing hysteresis --min-duration 1": {
        "window": "1.5s",
        "smoothing": {"method": "hysteresis", "min_duration": 1.0},
    },
}


def seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def cpu_seconds() -> float:
    """This process's CPU time and its finished children's: eval's fits run in forked workers (`--jobs`)."""
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


def cell(store: Path, folder: Path, splits: int, seed: int, overrides: dict) -> tuple[str, float]:
    if "smoothing" in overrides:
        overrides = {**overrides, "smoothing": SmoothingConfig(**overrides["smoothing"])}
    start, cpu = time.perf_counter(), cpu_seconds()
    metrics = evaluate(
        store, folder, EvalOptions(split_by="stream", splits=splits, seed=seed), overrides=overrides, reporter=QUIET
    )["stream"]
    wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    rule_result = next(r for r in metrics.results if r.scoring == "rule")
    s = next(r for r in metrics.results if r.streams is not None).streams
    decisions = dict.fromkeys(
        f"{split.window} + {describe(split.smoothing or SmoothingConfig())}" for split in rule_result.splits
    )
    row = [
        seconds(s.onset.median_s),
        seconds(s.onset.p90_s),
        f"{s.onset.misses} of {s.onset.n}",
        str(s.onset.already),
        seconds(s.onset.fresh_median_s),
        f"{s.false_starts_per_minute:.2f}",
        seconds(s.offset.median_s),
        f"{s.offset.misses} of {s.offset.n}",
        f"{s.start_events_per_stream:.2f}",
        f"{s.frame_accuracy:.3f}",
        " ".join(seconds(t.delay_s) if t.delay_s is not None else "never" for t in s.real) or "-",
        f"{rule_result.pooled.accuracy:.3f} / {rule_result.pooled.roc_auc:.3f}",
        "; ".join(decisions),
        f"{wall:.0f} ({cpu:.0f} CPU)",
    ]
    return " | ".join(row), wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=next((p for p in STORES if p.is_file()), STORES[0]))
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", default=None, help="variant labels to run (default: all)")
    args = parser.parse_args()
    if not args.store.is_file():
        sys.exit(f"{args.store}: not found; run `handover datasets fetch kwan2020` first")
    chosen = {k: v for k, v in VARIANTS.items() if args.only is None or k in args.only}
    print(f"kwan2020 ({args.store}), {args.splits} by-video folds, seed {args.seed}; "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}\n")  # fmt: skip
    print("| variant | onset median s | onset p90 s | missed offers | on before offer | onset median, off before s "
          "| false starts / min "
          "| off delay median s | never off | starts / stream | frame acc. | video 13 off s | by video acc. / AUC "
          "| window + rule (per fold) | s (wall, CPU) |")  # fmt: skip
    print("|" + " --- |" * 15)
    total = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        for index, (label, overrides) in enumerate(chosen.items()):
            row, _ = cell(args.store, Path(out) / str(index), args.splits, args.seed, overrides)
            print(f"| {label} | {row} |", flush=True)
    print(f"\ntotal {time.perf_counter() - total:.0f} s")


if __name__ == "__main__":
    main()
