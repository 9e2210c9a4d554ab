"""Every representation × method × protocol of `handover eval` on the authors' released store (kwan2020), under
both scorings, with the time of each cell; then what each lever and each perception module does, by video.

    .venv/bin/python benchmarks/kwan2020.py [--store PATH] [--splits 5] [--seed 0] [--slow] [--levers]

--store defaults to datasets/kwan2020/post_processing.json, else ../shared/datasets/kwan2020/post_processing.json
(`handover datasets fetch kwan2020` downloads it). --slow adds the paper's own MLP recipe (about 12 min a fit on
2 cores). --levers adds the lever and ablation tables (mirror augmentation, temporal context, --without).
Prints markdown tables on stdout. By frame the number is the mean accuracy over the splits; by video it is the
pooled accuracy and ROC-AUC over all test frames of all folds (whole videos held out).

The first table compares the per-frame classifiers (`--window 1` everywhere); the second adds decision windows,
the default's `--window auto` (chosen on each fold's training videos) and fixed windows beside it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from handover_cli.config import EvalOptions
from handover_cli.console import QUIET
from handover_cli.learning.choices import MODULES
from handover_cli.learning.features import REPRESENTATIONS
from handover_cli.stages.evaluate import evaluate

STORES = [Path("datasets/kwan2020/post_processing.json"), Path("../shared/datasets/kwan2020/post_processing.json")]
METHODS = ["mlp", "logreg", "hgb"]


def cell(
    store: Path, folder: Path, protocol: str, splits: int, seed: int, overrides: dict, **options
) -> tuple[dict, float]:
    """{scoring: (accuracy, roc_auc)} for one eval, and its wall time."""
    start = time.perf_counter()
    options = EvalOptions(split_by=protocol, splits=splits, seed=seed, **options)
    metrics = evaluate(store, folder, options, overrides=overrides, reporter=QUIET)
    wall = time.perf_counter() - start
    values = {}
    for result in metrics[protocol].results:
        summary = result.pooled if protocol == "video" else result.mean
        values[result.scoring] = (summary.accuracy, summary.roc_auc)
    return values, wall


def fmt(values: dict, scoring: str) -> str:
    accuracy, auc = values[scoring]
    return f"{accuracy:.3f} / {auc:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=next((p for p in STORES if p.is_file()), STORES[0]))
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--slow", action="store_true", help="also the paper preset (about 12 min a fit)")
    parser.add_argument("--levers", action="store_true", help="also the lever and module tables")
    args = parser.parse_args()
    if not args.store.is_file():
        sys.exit(f"{args.store}: not found; run `handover datasets fetch kwan2020` first")

    total = time.perf_counter()
    out = tempfile.TemporaryDirectory()
    folder = Path(out.name)
    jobs = [(method, "default") for method in METHODS] + ([("mlp", "paper")] if args.slow else [])
    print(f"kwan2020 ({args.store}), {args.splits} splits, seed {args.seed}; accuracy / ROC-AUC; rule | stored\n")
    print("| representation | method | by frame, rule | by frame, stored | by video (pooled), rule | by video, stored "
          "| s (frame + video) |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in REPRESENTATIONS:
        for method, preset in jobs:
            options = {"representation": [name], "method": [method], "preset": preset, "overrides": {"window": 1}}
            frame, t_frame = cell(args.store, folder / "f", "frame", args.splits, args.seed, **options)
            video, t_video = cell(args.store, folder / "v", "video", args.splits, args.seed, **options)
            label = method if preset == "default" else f"{method} ({preset} preset)"
            print(
                f"| {name} | {label} | {fmt(frame, 'rule')} | {fmt(frame, 'stored')} | {fmt(video, 'rule')} "
                f"| {fmt(video, 'stored')} | {t_frame:.1f} + {t_video:.1f} |",
                flush=True,
            )
    decision_windows(args, folder)
    if args.levers:
        levers(args, folder)
    print(f"\ntotal {time.perf_counter() - total:.0f} s")


def decision_windows(args, folder: Path) -> None:
    """The camera-invariant representations with the quick methods, by video, per frame and with windows."""
    print("\n| representation | method | --window | by video (pooled), rule | by video, stored | s |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in (n for n, rep in REPRESENTATIONS.items() if rep.camera_invariant):
        for method in ("hgb", "logreg"):
            for window in ("auto", 1, 10, 40):
                options = {"representation": [name], "method": [method], "overrides": {"window": window}}
                video, wall = cell(args.store, folder / "w", "video", args.splits, args.seed, **options)
                print(
                    f"| {name} | {method} | {window} | {fmt(video, 'rule')} | {fmt(video, 'stored')} | {wall:.1f} |",
                    flush=True,
                )


def levers(args, folder: Path) -> None:
    """By video (pooled, rule scoring) for the default method: each lever on top of each representation, then
    each module left out of the default representation, by frame and by video."""
    print("\n| representation | method | lever | by video (pooled), rule | by video, stored |")
    print("| --- | --- | --- | --- | --- |")
    variants = {"none": {}, "--augment mirror": {"augment": ["mirror"]}}
    variants |= {f"--context {k}": {"context": k} for k in (3, 6)}
    for name in ("geometry", "invariant", "relative", "absolute", "normalised"):
        for method in ("hgb", "mlp"):
            for lever, overrides in variants.items():
                options = {"representation": [name], "method": [method], "overrides": {"window": 1, **overrides}}
                video, _ = cell(args.store, folder / "l", "video", args.splits, args.seed, **options)
                print(f"| {name} | {method} | {lever} | {fmt(video, 'rule')} | {fmt(video, 'stored')} |", flush=True)
    print("\n| default (geometry / hgb / --window auto) | by frame, rule | by video (pooled), rule |")
    print("| --- | --- | --- |")
    for module in ("(all modules)", *MODULES):
        overrides = {} if module.startswith("(") else {"without": [module]}
        frame, _ = cell(args.store, folder / "m", "frame", args.splits, args.seed, overrides=overrides)
        video, _ = cell(args.store, folder / "m", "video", args.splits, args.seed, overrides=overrides)
        label = module if module.startswith("(") else f"--without {module}"
        print(f"| {label} | {fmt(frame, 'rule')} | {fmt(video, 'rule')} |", flush=True)


if __name__ == "__main__":
    main()
