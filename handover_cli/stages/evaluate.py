"""`handover eval`: representations × methods, each fitted and scored on every one of a set of saved splits,
under both scorings (`rule`, the paper's; `stored`, end to end).

runs/NAME/ splits.json, metrics.json, roc.png, confusion.png; with `--split-by both`, one such set in
runs/NAME/frame/ and one in runs/NAME/video/, and a table contrasting the two protocols; with `--split-by stream`,
the by-video folds, their test videos spliced into streams (`stages/evaluate_streams.py`) and `streams.png`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from handover_cli.config import EvalConfig, EvalOptions, ascii_digits, build, default_method
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_json, ensure_dir, read_json, validate
from handover_cli.learning.features import IMAGE_REPRESENTATION, REPRESENTATIONS, check_fields, get_representation
from handover_cli.learning.fitting import check_run_folder, usable_frames
from handover_cli.learning.methods import IMAGE_METHODS, METHODS
from handover_cli.learning.metrics import (
    SCORINGS,
    metric_values,
    per_video,
    pooled_values,
    record_labels,
    split_metrics,
    summarise,
    video_bootstrap,
)
from handover_cli.learning.option_values import expand_choices, given_config
from handover_cli.learning.splits import SPLITS_FILE, check_splits, make_splits, n_videos
from handover_cli.learning.stream_scores import RESAMPLES
from handover_cli.learning.streams import summarise_streams
from handover_cli.learning.temporal import describe, model_rule
from handover_cli.learning.timeline import check_frame_rate
from handover_cli.render.plots import confusion_matrices, roc_curves
from handover_cli.schemas import (
    ArtifactMeta,
    BudgetChoice,
    FrameRecord,
    MethodResult,
    Metrics,
    SplitMetrics,
    SplitsFile,
    StreamOutcome,
    TrainConfig,
    check_schema_version,
    input_file,
)
from handover_cli.stages.evaluate_folds import BY_VIDEO, Plan, run_folds
from handover_cli.stages.evaluate_streams import (
    Trace,
    draw_operating_points,
    draw_streams,
    headline_table,
    operating_points,
    operating_table,
    real_changes_line,
    stream_table,
)

PROTOCOLS = ("frame", "video")


@dataclass
class Job:
    """One representation × method, fitted on every split; its test predictions kept for every scoring."""

    config: TrainConfig
    tests: list[list[FrameRecord]] = field(default_factory=list)
    probabilities: list[np.ndarray] = field(default_factory=list)
    n_train: list[int] = field(default_factory=list)
    fitted: list[TrainConfig] = field(default_factory=list)  # each split's model's config (its decision)
    streams: list[StreamOutcome] = field(default_factory=list)
    traces: list[Trace] = field(default_factory=list)
    points: list[tuple[BudgetChoice, list[StreamOutcome]]] = field(default_factory=list)  # every split's, in order

    @property
    def name(self) -> str:
        return f"{self.config.representation} / {self.config.method}"

    def labels(self, scoring: str) -> list[np.ndarray]:
        return [record_labels(test, scoring) for test in self.tests]

    def split_scores(self, scoring: str) -> list[SplitMetrics]:
        return [
            split_metrics(metric_values(labels, probabilities, self.config.threshold), n_train, fitted)
            for labels, probabilities, n_train, fitted in zip(
                self.labels(scoring), self.probabilities, self.n_train, self.fitted, strict=True
            )
        ]


def parse_splits(value: str | int) -> int | str:
    """`--splits`: a number of splits, or `loo` (one fold per video)."""
    text = str(value).strip().lower()
    if text == "loo":
        return "loo"
    digits = text.removeprefix("-")
    if not ascii_digits(digits):
        raise InputError(f"--splits {value!r}: give a number of splits, or loo (leave one video out)")
    return int(text)  # EvalConfig checks the range


def load_splits(path: Path) -> SplitsFile:
    give = "give the splits.json that `handover eval` wrote"
    data = read_json(path, "splits file", give)
    if not isinstance(data, dict) or data.get("kind") != "splits":
        raise InputError(f"{path}: not a splits file; {give}")
    check_schema_version(path, data)
    return validate(path, SplitsFile, data)


def evaluate(
    store_path: Path,
    out_dir: Path,
    options: EvalOptions,
    *,
    overrides: dict[str, Any] | None = None,
    reporter: Reporter = QUIET,
) -> dict[str, Metrics]:
    """Metrics per protocol ("frame", "video", "paper", "stream"). `options.representation`/`method` accept comma
    lists and "all"; no method means the preset's default; `splits` "loo" holds out one video per split. By
    stream, each fold's model decides with its own window and rule (`overrides` "window" and "smoothing" set them,
    as `train` would); frames without a time get frame / `frame_rate`; `jobs` processes fit side by side (0: one
    per CPU), with the same numbers as one."""
    store_path, out_dir = Path(store_path), Path(out_dir)
    representations = expand_choices(
        options.representation, list(REPRESENTATIONS), "representation", lambda name: get_representation(name).name
    )
    methods = expand_choices(list(options.method) or [default_method(options.preset)], list(METHODS), "method")
    eval_config = _protocol(options)
    seed = eval_config.seed
    overrides = dict(overrides or {})
    # Every option is checked before the store is read.
    configs = _configs(representations, methods, options.preset, overrides, seed)
    check_frame_rate(options.frame_rate)
    check_run_folder(out_dir, "eval")
    saved = _saved_splits(eval_config, options.splits_file)
    _, records, excluded = usable_frames(store_path, reporter, options.frame_rate)
    for name in representations:
        check_fields(name, records, str(store_path))
    by_key = {record.key: record for record in records}
    plan = _split_plan(eval_config, saved, options.splits_file, records, by_key, store_path)
    inputs = [input_file(path) for path in (store_path, options.splits_file) if path is not None]
    settings = {
        "store": str(store_path),
        "n_frames": len(records),
        "n_excluded": excluded,
        "preset": options.preset,
        "overrides": overrides,
        "fit_seed": seed,
        "frame_rate": options.frame_rate,
    }
    results: dict[str, Metrics] = {}
    for protocol, splits in plan.items():
        jobs = [Job(config) for config in configs]
        folder = ensure_dir(out_dir / protocol if len(plan) > 1 else out_dir)
        _run(jobs, Plan(configs, splits, by_key, store_path), eval_config.jobs, reporter)
        meta = ArtifactMeta(config={**settings, "split_by": protocol}, inputs=list(inputs))
        metrics = _write(folder, splits, jobs, meta)
        reporter.print(_table(metrics, jobs, folder))
        if protocol == "stream":
            _print_streams(metrics, jobs, folder, reporter)
        results[protocol] = metrics
    if len(results) > 1:
        reporter.print(_contrast(results["frame"], results["video"]))
    return results


def _protocol(options: EvalOptions) -> EvalConfig:
    """The protocol options validated by `EvalConfig` (its bounds), and `--splits loo` only by video."""
    protocol = build(
        EvalConfig,
        splits=parse_splits(options.splits),
        split_by=options.split_by,
        test_fraction=options.test_fraction,
        jobs=options.jobs,
        **({} if options.seed is None else {"seed": options.seed}),
    )
    if protocol.splits == "loo" and protocol.split_by not in (None, "video"):
        raise InputError(
            f"--splits loo holds out one video per split: use it with --split-by video, not {protocol.split_by}"
        )
    return protocol


def _saved_splits(protocol: EvalConfig, splits_file: Path | None) -> SplitsFile | None:
    """`--splits-file`, read and checked against `--split-by` before the store is read."""
    if splits_file is None:
        return None
    saved = load_splits(splits_file)
    if protocol.split_by == "stream" and saved.split_by == "video":  # streams are spliced from by-video folds
        saved = saved.model_copy(update={"split_by": "stream"})
    if protocol.split_by not in (None, saved.split_by):
        raise InputError(
            f"--split-by {protocol.split_by} but {splits_file} holds {saved.split_by} splits; drop one of them"
        )
    return saved


def _split_plan(
    protocol: EvalConfig,
    saved: SplitsFile | None,
    splits_file: Path | None,
    records: list[FrameRecord],
    by_key: dict[str, FrameRecord],
    store_path: Path,
) -> dict[str, SplitsFile]:
    """The splits of each protocol to run: those `--splits-file` holds, checked against the store, or made here."""
    split_by, n_splits, seed = protocol.split_by, protocol.splits, protocol.seed
    if saved is not None:
        check_splits(saved, by_key, splits_file, store_path)
        return {saved.split_by: saved}
    if n_splits == "loo":
        split_by, n_splits = "video", n_videos(records)
    return {
        name: _make_splits(records, name, n_splits, seed, protocol.test_fraction)
        for name in (PROTOCOLS if split_by == "both" else (split_by or "frame",))
    }


def _make_splits(
    records: Sequence[FrameRecord], protocol: str, n_splits: int, seed: int, test_fraction: float
) -> SplitsFile:
    """By stream, the by-video folds (their test videos are spliced into streams after fitting)."""
    if protocol != "stream":
        return make_splits(records, protocol, n_splits, seed, test_fraction)
    return make_splits(records, "video", n_splits, seed).model_copy(update={"split_by": "stream"})


def _print_streams(metrics: Metrics, jobs: list[Job], folder: Path, reporter: Reporter) -> None:
    carrying = [result for result in metrics.results if result.streams is not None]
    reporter.print(headline_table(carrying, folder))
    reporter.print(stream_table(carrying, folder))
    if any(result.operating_points for result in carrying):
        reporter.print(operating_table(carrying))
    for job, result in zip(jobs, carrying, strict=True):
        reporter.notice(f"{job.name}, decisions by split: {_decisions(job)}")
        line = real_changes_line(result)
        if line is not None:
            reporter.notice(line)


def _decisions(job: Job) -> str:
    """Each split's window and rule (each split's model chose its own on its training videos)."""
    return "; ".join(
        f"{index}: window {config.window}, {describe(model_rule(config))}" for index, config in enumerate(job.fitted)
    )


def _configs(
    representations: Sequence[str], methods: Sequence[str], preset: str, overrides: dict[str, Any], seed: int
) -> list[TrainConfig]:
    """Configs built (and so validated) before any fitting starts; each of `overrides` is a value given, None too
    (`smoothing` None: per frame)."""
    configs = []
    for method in methods:
        names = [IMAGE_REPRESENTATION] if method in IMAGE_METHODS else representations
        given = {"preset": preset, "method": method, **overrides, "seed": seed}
        configs += [given_config({**given, "representation": name}) for name in names]
    return configs


def _run(jobs: list[Job], plan: Plan, n_jobs: int, reporter: Reporter) -> None:
    for job, folds in zip(jobs, run_folds(plan, n_jobs, reporter), strict=True):
        for split, fold in zip(plan.splits.splits, folds, strict=True):
            job.tests.append([plan.by_key[key] for key in split.test])
            job.probabilities.append(fold.probabilities)
            job.n_train.append(len(split.train))
            job.fitted.append(fold.fitted)
            job.streams += fold.streams
            job.traces += fold.traces
            job.points += fold.points


def _result(job: Job, scoring: str, by_video: bool, seed: int) -> MethodResult:
    splits = job.split_scores(scoring)
    mean, std = summarise(splits)
    labels, probabilities = np.concatenate(job.labels(scoring)), np.concatenate(job.probabilities)
    threshold = job.config.threshold
    extra = {}
    if by_video:
        videos = np.asarray([record.video_name for test in job.tests for record in test])
        extra = {
            "per_video": per_video(videos, labels, probabilities, threshold),
            "interval": video_bootstrap(videos, labels, probabilities, threshold, seed),
        }
    if job.streams and scoring == "stored":  # streams are judged on the stored labels
        extra["streams"] = summarise_streams(job.streams, RESAMPLES, seed)
        parts = [(choice.false_alarms_per_hour, [choice], outcomes) for choice, outcomes in job.points]
        extra["operating_points"] = operating_points(parts, seed)
    return MethodResult(
        representation=job.config.representation,
        method=job.config.method,
        scoring=scoring,
        mean=mean,
        std=std,
        pooled=pooled_values(labels, probabilities, threshold),
        splits=splits,
        **extra,
    )


def _write(folder: Path, splits: SplitsFile, jobs: list[Job], meta: ArtifactMeta) -> Metrics:
    by_video = splits.split_by in BY_VIDEO
    pairs = [(job, scoring) for job in jobs for scoring in SCORINGS]
    results = [_result(job, scoring, by_video, splits.seed) for job, scoring in pairs]
    metrics = Metrics(
        split_by=splits.split_by, n_splits=len(splits.splits), seed=splits.seed, results=results, meta=meta
    )
    splits_meta = meta.model_copy(update={"inputs": meta.inputs[:1]})
    atomic_write_json(folder / SPLITS_FILE, splits.model_copy(update={"meta": splits_meta}))
    atomic_write_json(folder / "metrics.json", metrics)
    title = f"by {splits.split_by}, {len(splits.splits)} splits pooled"
    curves = [
        (
            f"{job.name}, {scoring} (AUC {_auc(result)})",
            np.concatenate(job.labels(scoring)),
            np.concatenate(job.probabilities),
        )
        for (job, scoring), result in zip(pairs, results, strict=True)
    ]
    roc_curves(curves, folder / "roc.png", f"ROC, {title}")
    confusion_matrices(
        [(f"{result.representation} / {result.method}, {result.scoring}", _confusion(result)) for result in results],
        folder / "confusion.png",
        f"confusion, {title}",
    )
    if splits.split_by == "stream" and jobs[0].traces:
        draw_streams(jobs[0].traces, folder / "streams.png", f"{jobs[0].name}: streams of split 0, as predict decides")
    if splits.split_by == "stream":
        draw_operating_points(results, folder / "operating_points.png", f"operating points, {title}")
    return metrics


def _confusion(result: MethodResult) -> np.ndarray:
    return np.sum([split.confusion for split in result.splits], axis=0)


def _auc(result: MethodResult) -> str:
    pooled = result.pooled
    return "-" if pooled is None or pooled.roc_auc is None else f"{pooled.roc_auc:.3f}"


def _pm(mean: float | None, std: float | None) -> str:
    return "-" if mean is None else f"{mean:.3f} ± {std:.3f}"


def _table(metrics: Metrics, jobs: list[Job], folder: Path) -> Table:
    """One row per representation × method: both scorings' accuracy side by side, the rest under rule scoring
    (the paper's); by video, pooled values with the bootstrap interval over videos."""
    sizes = metrics.results[0].splits[0] if metrics.results else None
    frames = f", {sizes.n_train} train / {sizes.n_test} test frames in split 0" if sizes else ""
    by_video = metrics.split_by in BY_VIDEO
    table = Table(
        title=f"by {metrics.split_by}: mean ± std over {metrics.n_splits} splits{frames} -> {folder}",
        title_justify="left",
    )
    columns = ["representation", "method", "accuracy (rule)", "accuracy (stored)", "F1 (rule)"]
    columns += ["ROC-AUC (rule)", "ROC-AUC (stored)", "Σ tn fp / fn tp (rule)"]
    if by_video:
        columns += ["pooled accuracy (rule) [95 % CI]", "pooled ROC-AUC (rule) [95 % CI]"]
    for column in columns:
        table.add_column(column)
    results = {(r.representation, r.method, r.scoring): r for r in metrics.results}
    for job in jobs:
        key = (job.config.representation, job.config.method)
        rule, stored = results[(*key, "rule")], results[(*key, "stored")]
        cells = [_pm(rule.mean.accuracy, rule.std.accuracy), _pm(stored.mean.accuracy, stored.std.accuracy)]
        (tn, fp), (fn, tp) = _confusion(rule).tolist()
        cells += [_pm(rule.mean.f1, rule.std.f1), _pm(rule.mean.roc_auc, rule.std.roc_auc)]
        cells += [_pm(stored.mean.roc_auc, stored.std.roc_auc), f"{tn} {fp} / {fn} {tp}"]
        if by_video:
            cells += [
                _ci(rule.pooled.accuracy, rule.interval.accuracy),
                _ci(rule.pooled.roc_auc, rule.interval.roc_auc),
            ]
        table.add_row(*key, *cells)
    return table


def _ci(value: float | None, interval: list[float]) -> str:
    if value is None:
        return "-"
    return f"{value:.3f} [{interval[0]:.3f}, {interval[1]:.3f}]" if interval else f"{value:.3f}"


def _contrast(frame: Metrics, video: Metrics) -> Table:
    """Side by side; ROC-AUC does not depend on the class balance of the test sets (by-video ones are not
    balanced), so its gap is the fair measure of what frames of already-seen videos add."""
    table = Table(
        title="by frame against by video (people and rooms never seen in training), rule scoring",
        title_justify="left",
    )
    columns = ["representation", "method", "accuracy by frame", "accuracy by video", "ROC-AUC by frame"]
    for column in [*columns, "ROC-AUC by video", "AUC gap"]:
        table.add_column(column)
    rule = [(a, b) for a, b in zip(frame.results, video.results, strict=True) if a.scoring == "rule"]
    for by_frame, by_video in rule:
        aucs = by_frame.mean.roc_auc, by_video.mean.roc_auc
        gap = "-" if None in aucs else f"{aucs[0] - aucs[1]:+.3f}"
        table.add_row(
            by_frame.representation,
            by_frame.method,
            _pm(by_frame.mean.accuracy, by_frame.std.accuracy),
            _pm(by_video.mean.accuracy, by_video.std.accuracy),
            _pm(by_frame.mean.roc_auc, by_frame.std.roc_auc),
            _pm(by_video.mean.roc_auc, by_video.std.roc_auc),
            gap,
        )
    return table
