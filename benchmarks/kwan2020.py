"""Every representation × method × protocol of `handover eval` on the authors' released store (kwan2020), under
both scorings, with the time of each cell; then what each lever and each perception module does, by video.

    .venv/bin/python benchmarks/kwan2020.py [--store PATH] [--splits 5] [--seed 0] [--slow] [--levers]

--store defaults to datasets/kwan2020/post_processing.json, else ../shared/datasets/kwan2020/post_processing.json
(`handover datasets fetch kwan2020` downloads it). --slow adds the paper's own MLP recipe (about 12 min a fit on
2 cores). --levers adds the lever and ablation tables (mirror augmentation, temporal context, --without).
Prints markdown tables on stdout. By frame the number is the mean accuracy over the splits; by video it is the
pooled accuracy and ROC-AUC over all test frames of all folds (whole videos held out).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from handover_cli.console import QUIET
from handover_cli.learning.catalog import MODULES
from handover_cli.learning.features import REPRESENTATIONS
from handover_cli.stages.evaluate import evaluate

STORES = [Path("datasets/kwan2020/post_processing.json"), Path("../shared/datasets/kwan2020/post_processing.json")]
METHODS = ["mlp", "logreg", "hgb"]


def cell(store: Path, folder: Path, protocol: str, splits: int, seed: int, **options) -> tuple[dict, float]:
    """{scoring: (accuracy, roc_auc)} for one eval, and its wall time."""
    start = time.perf_counter()
    metrics = evaluate(store, folder, split_by=protocol, n_splits=splits, seed=seed, reporter=QUIET, **options)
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
            options = {"representations": [name], "methods": [method], "preset": preset}
            frame, t_frame = cell(args.store, folder / "f", "frame", args.splits, args.seed, **options)
            video, t_video = cell(args.store, folder / "v", "video", args.splits, args.seed, **options)
            label = method if preset == "default" else f"{method} ({preset} preset)"
            print(
                f"| {name} | {label} | {fmt(frame, 'rule')} | {fmt(frame, 'stored')} | {fmt(video, 'rule')} "
                f"| {fmt(video, 'stored')} | {t_frame:.1f} + {t_video:.1f} |",
                flush=True,
            )
    if args.levers:
        levers(args, folder)
    print(f"\ntotal {time.perf_counter() - total:.0f} s")


def levers(args, folder: Path) -> None:
    """By video (pooled, rule scoring) for the default method: each lever on top of each representation, then
    each module left out of the default representation, by frame and by video."""
    print("\n| representation | method | lever | by video (pooled), rule | by video, stored |")
    print("| --- | --- | --- | --- | --- |")
    variants = {"none": {}, "--augment mirror": {"augment": ["mirror"]}}
    variants |= {f"--context {k}": {"context": k} for k in (3, 6)}
    for name in ("invariant", "relative", "absolute", "normalised"):
        for method in ("hgb", "mlp"):
            for lever, overrides in variants.items():
                options = {"representations": [name], "methods": [method], "overrides": overrides}
                video, _ = cell(args.store, folder / "l", "video", args.splits, args.seed, **options)
                print(f"| {name} | {method} | {lever} | {fmt(video, 'rule')} | {fmt(video, 'stored')} |", flush=True)
    print("\n| default (invariant / hgb) | by frame, rule | by video (pooled), rule |")
    print("| --- | --- | --- |")
    for module in ("(all modules)", *MODULES):
        overrides = {} if module.startswith("(") else {"without": [module]}
        frame, _ = cell(args.store, folder / "m", "frame", args.splits, args.seed, overrides=overrides)
        video, _ = cell(args.store, folder / "m", "video", args.splits, args.seed, overrides=overrides)
        label = module if module.startswith("(") else f"--without {module}"
        print(f"| {label} | {fmt(frame, 'rule')} | {fmt(video, 'rule')} |", flush=True)


if __name__ == "__main__":
    main()
