"""`handover eval --seeds 0-4`: the by-video or by-stream protocol run once per fold seed (RUN/seed-N/, each a
complete `eval`), then pooled in RUN/metrics.json: every seed's streams judged together, their headline figures
with intervals by bootstrap over the source recordings (which every seed holds, so more seeds add fold draws,
never recordings), and each seed's by-video scores with their mean and spread.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handover_cli.config import EvalOptions, ascii_digits
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_json, ensure_dir
from handover_cli.learning.metrics import summarise
from handover_cli.learning.stream_scores import RESAMPLES
from handover_cli.learning.streams import summarise_streams
from handover_cli.schemas import ArtifactMeta, MethodResult, Metrics, input_file
from handover_cli.stages.evaluate_streams import (
    draw_operating_points,
    headline_table,
    operating_points,
    operating_table,
    stream_table,
)

MAX_SEEDS = 100
POOLED = ("video", "stream")


def parse_seeds(value: str) -> list[int]:
    """`--seeds`: A-B (inclusive) or A,B,...; distinct, in the order given."""
    text = str(value).strip()
    first, dash, last = text.partition("-")
    parts = [first, last] if dash else text.split(",")
    if not all(ascii_digits(part.strip()) and len(part.strip()) <= 9 for part in parts):
        raise InputError(f"--seeds {value!r}: give a range A-B or a list A,B,... of seeds (e.g. 0-4)")
    numbers = [int(part) for part in parts]
    seeds = list(range(numbers[0], numbers[1] + 1)) if dash else list(dict.fromkeys(numbers))
    if not 1 <= len(seeds) <= MAX_SEEDS:
        raise InputError(f"--seeds {value}: give between 1 and {MAX_SEEDS} seeds, the first no greater than the last")
    return seeds


def pooled_result(results: Sequence[MethodResult], seeds: Sequence[int]) -> MethodResult:
    """One representation × method over every seed: each seed's pooled scores summarised (mean ± std over the
    seeds), its splits kept, its streams judged together."""
    first = results[0]
    mean, std = summarise([r.pooled for r in results])
    streams = [outcome for r in results if r.streams is not None for outcome in r.streams.streams]
    pooled = summarise_streams(streams, RESAMPLES, seeds[0]) if streams else None
    parts = [(p.false_alarms_per_hour, p.choices, p.streams) for r in results for p in r.operating_points]
    return MethodResult(
        representation=first.representation,
        method=first.method,
        scoring=first.scoring,
        mean=mean,
        std=std,
        splits=[split for r in results for split in r.splits],
        streams=pooled.model_copy(update={"seeds": list(seeds)}) if pooled else None,
        operating_points=operating_points(parts, seeds[0]),
    )


def evaluate_each(
    store_path: Path,
    out_dir: Path,
    seeds: str | None,
    evaluate,
    options: EvalOptions,
    overrides: dict[str, Any] | None = None,
    reporter: Reporter = QUIET,
) -> dict[str, Metrics]:
    """`handover eval` with or without `--seeds` (the CLI's and the API's one way in): the metrics per protocol."""
    if seeds is None:
        return evaluate(store_path, out_dir, options, overrides=overrides, reporter=reporter)
    if options.seed is not None or options.splits_file is not None:
        raise InputError("--seeds draws each seed's folds: drop --seed and --splits-file")
    pooled = evaluate_seeds(store_path, out_dir, parse_seeds(seeds), evaluate, options, overrides, reporter)
    return {pooled.split_by: pooled}


def evaluate_seeds(
    store_path: Path,
    out_dir: Path,
    seeds: Sequence[int],
    evaluate,
    options: EvalOptions,
    overrides: dict[str, Any] | None = None,
    reporter: Reporter = QUIET,
) -> Metrics:
    """`evaluate` (the stage, with `options` and `overrides`) once per seed in out_dir/seed-N, pooled in
    out_dir/metrics.json."""
    split_by = options.split_by
    if split_by not in POOLED:
        given = split_by or "frame"
        raise InputError(f"--seeds pools by-video folds: use it with --split-by video or stream, not {given}")
    out_dir = ensure_dir(Path(out_dir))
    runs = []
    for seed in seeds:
        reporter.notice(f"seed {seed} of {', '.join(map(str, seeds))} -> {out_dir / f'seed-{seed}'}")
        each = dataclasses.replace(options, seed=seed)
        runs.append(evaluate(store_path, out_dir / f"seed-{seed}", each, overrides=overrides, reporter=QUIET)[split_by])
    results = [pooled_result([run.results[index] for run in runs], seeds) for index in range(len(runs[0].results))]
    meta = ArtifactMeta(config={"seeds": list(seeds), "split_by": split_by}, inputs=[input_file(Path(store_path))])
    metrics = Metrics(
        split_by=split_by, n_splits=sum(run.n_splits for run in runs), seed=seeds[0], results=results, meta=meta
    )
    atomic_write_json(out_dir / "metrics.json", metrics)
    title = f"{len(seeds)} fold seeds pooled"
    draw_operating_points(metrics.results, out_dir / "operating_points.png", f"operating points, {title}")
    _print(metrics, runs, out_dir, reporter)
    return metrics


def _print(metrics: Metrics, runs: Sequence[Metrics], folder: Path, reporter: Reporter) -> None:
    for index, result in enumerate(metrics.results):
        if result.scoring != "rule":
            continue
        each = [run.results[index].pooled for run in runs]
        accuracy = ", ".join(f"{v.accuracy:.3f}" for v in each)
        auc = ", ".join("-" if v.roc_auc is None else f"{v.roc_auc:.3f}" for v in each)
        reporter.notice(
            f"{result.representation} / {result.method}, by video (rule, pooled per seed): accuracy {accuracy} "
            f"(mean {np.mean([v.accuracy for v in each]):.3f}); ROC-AUC {auc}"
        )
    carrying = [result for result in metrics.results if result.streams is not None]
    if carrying:
        reporter.print(headline_table(carrying, folder))
        reporter.print(stream_table(carrying, folder))
        if any(result.operating_points for result in carrying):
            reporter.print(operating_table(carrying))
