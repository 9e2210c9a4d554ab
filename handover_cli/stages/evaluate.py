"""`handover eval`: representations × methods, each fitted and scored on every one of a set of saved splits.

runs/NAME/ splits.json, metrics.json, roc.png, confusion.png; with `--split-by both`, one such set in
runs/NAME/frame/ and one in runs/NAME/video/, and a table contrasting the two protocols.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.learning.features import REPRESENTATIONS
from handover_cli.learning.methods import IMAGE_METHODS, METHODS
from handover_cli.learning.metrics import METRIC_NAMES, metric_values, record_labels, split_metrics, summarise
from handover_cli.learning.presets import expand_choices, make_config
from handover_cli.learning.splits import check_split_options, check_splits, make_splits
from handover_cli.plots import confusion_matrices, roc_curves
from handover_cli.schemas import (
    ArtifactMeta,
    FrameRecord,
    MethodResult,
    Metrics,
    SplitMetrics,
    SplitsFile,
    TrainConfig,
    check_schema_version,
    input_file,
)
from handover_cli.stages.train import fit_method, usable_frames
from handover_cli.store import atomic_write_json, ensure_dir, read_json, validate

PROTOCOLS = ("frame", "video")
IMAGE_REPRESENTATION = "image"


@dataclass
class Job:
    """One representation × method, fitted on every split."""

    config: TrainConfig
    splits: list[SplitMetrics] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    probabilities: list[np.ndarray] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.config.representation} / {self.config.method}"


def load_splits(path: Path) -> SplitsFile:
    data = read_json(path, "splits file")
    if not isinstance(data, dict) or data.get("kind") != "splits":
        raise InputError(f"{path}: not a splits file; give the splits.json that `handover eval` wrote")
    check_schema_version(path, data)
    return validate(path, SplitsFile, data)


def evaluate(
    store_path: Path,
    out_dir: Path,
    *,
    representations: Sequence[str] = ("relative",),
    methods: Sequence[str] = ("mlp",),
    split_by: str | None = None,
    n_splits: int = 5,
    seed: int = 0,
    test_fraction: float = 0.2,
    preset: str = "default",
    overrides: dict[str, Any] | None = None,
    splits_file: Path | None = None,
    reporter: Reporter = QUIET,
) -> dict[str, Metrics]:
    """Metrics per protocol ("frame", "video"). `representations`/`methods` accept comma lists and "all"."""
    store_path, out_dir = Path(store_path), Path(out_dir)
    representations = expand_choices(representations, list(REPRESENTATIONS), "representation")
    methods = expand_choices(methods, list(METHODS), "method")
    overrides = {name: value for name, value in (overrides or {}).items() if value is not None}
    # Every option is checked before the store is read.
    configs = _configs(representations, methods, preset, overrides, seed)
    check_split_options(n_splits, test_fraction)
    _, records, excluded = usable_frames(store_path, reporter)
    by_key = {record.key: record for record in records}

    inputs = [input_file(store_path)]
    if splits_file is not None:
        saved = load_splits(splits_file)
        check_splits(saved, by_key, splits_file, store_path)
        if split_by not in (None, saved.split_by):
            raise InputError(f"--split-by {split_by} but {splits_file} holds {saved.split_by} splits; drop one of them")
        plan = {saved.split_by: saved}
        inputs.append(input_file(splits_file))
    else:
        protocols = PROTOCOLS if split_by == "both" else (split_by or "frame",)
        plan = {protocol: make_splits(records, protocol, n_splits, seed, test_fraction) for protocol in protocols}

    settings = {
        "store": str(store_path),
        "n_frames": len(records),
        "n_excluded": excluded,
        "preset": preset,
        "overrides": overrides,
        "fit_seed": seed,
    }
    results: dict[str, Metrics] = {}
    for protocol, splits in plan.items():
        jobs = [Job(config) for config in configs]
        _run(jobs, splits, by_key, store_path, reporter)
        folder = ensure_dir(out_dir / protocol if len(plan) > 1 else out_dir)
        meta = ArtifactMeta(config={**settings, "split_by": protocol}, inputs=list(inputs))
        metrics = _write(folder, splits, jobs, meta)
        reporter.print(_table(metrics, jobs, folder))
        results[protocol] = metrics
    if len(results) > 1:
        reporter.print(_contrast(results["frame"], results["video"]))
    return results


def _configs(
    representations: Sequence[str], methods: Sequence[str], preset: str, overrides: dict[str, Any], seed: int
) -> list[TrainConfig]:
    """Configs built (and so validated) before any fitting starts."""
    configs = []
    for method in methods:
        names = [IMAGE_REPRESENTATION] if method in IMAGE_METHODS else representations
        configs += [make_config(preset, name, method, **{**overrides, "seed": seed}) for name in names]
    return configs


def _run(jobs: list[Job], splits: SplitsFile, by_key: dict[str, FrameRecord], store_path: Path, reporter: Reporter):
    with reporter.progress(len(jobs) * len(splits.splits), f"eval by {splits.split_by}", unit="fits") as advance:
        for job in jobs:
            for split in splits.splits:
                train = [by_key[key] for key in split.train]
                test = [by_key[key] for key in split.test]
                # Each split its own seed, all derived from the one recorded seed; by video, early stopping
                # also holds out whole videos, so it picks the epoch that carries over to unseen people.
                config = job.config.model_copy(
                    update={"seed": job.config.seed + split.index, "val_split_by": splits.split_by}
                )
                try:
                    predictor = fit_method(train, config, store_path, QUIET)
                except InputError as err:
                    raise InputError(f"{splits.split_by} split {split.index}, {job.name}: {err}") from err
                labels = record_labels(test)
                probabilities = predictor.predict_proba(test)
                job.splits.append(split_metrics(metric_values(labels, probabilities, config.threshold), len(train)))
                job.labels.append(labels)
                job.probabilities.append(probabilities)
                advance()


def _write(folder: Path, splits: SplitsFile, jobs: list[Job], meta: ArtifactMeta) -> Metrics:
    results = []
    for job in jobs:
        mean, std = summarise(job.splits)
        results.append(
            MethodResult(
                representation=job.config.representation,
                method=job.config.method,
                mean=mean,
                std=std,
                splits=job.splits,
            )
        )
    metrics = Metrics(
        split_by=splits.split_by, n_splits=len(splits.splits), seed=splits.seed, results=results, meta=meta
    )
    splits_meta = meta.model_copy(update={"inputs": meta.inputs[:1]})
    atomic_write_json(folder / "splits.json", splits.model_copy(update={"meta": splits_meta}))
    atomic_write_json(folder / "metrics.json", metrics)
    title = f"by {splits.split_by}, {len(splits.splits)} splits pooled"
    roc_curves(
        [(_label(job), np.concatenate(job.labels), np.concatenate(job.probabilities)) for job in jobs],
        folder / "roc.png",
        f"ROC, {title}",
    )
    confusion_matrices(
        [(job.name, np.sum([split.confusion for split in job.splits], axis=0)) for job in jobs],
        folder / "confusion.png",
        f"confusion, {title}",
    )
    return metrics


def _label(job: Job) -> str:
    mean, std = summarise(job.splits)
    auc = "-" if mean.roc_auc is None else f"{mean.roc_auc:.3f} ± {std.roc_auc:.3f}"
    return f"{job.name} (AUC {auc})"


def _pm(mean: float | None, std: float | None) -> str:
    return "-" if mean is None else f"{mean:.3f} ± {std:.3f}"


def _table(metrics: Metrics, jobs: list[Job], folder: Path) -> Table:
    sizes = metrics.results[0].splits[0] if metrics.results else None
    frames = f", {sizes.n_train} train / {sizes.n_test} test frames in split 0" if sizes else ""
    table = Table(
        title=f"by {metrics.split_by}: mean ± std over {metrics.n_splits} splits{frames} -> {folder}",
        title_justify="left",
    )
    for column in ("representation", "method", "accuracy", "precision", "recall", "F1", "ROC-AUC", "Σ tn fp / fn tp"):
        table.add_column(column)
    for result, job in zip(metrics.results, jobs, strict=True):
        (tn, fp), (fn, tp) = np.sum([split.confusion for split in job.splits], axis=0).tolist()
        cells = [_pm(getattr(result.mean, name), getattr(result.std, name)) for name in METRIC_NAMES]
        table.add_row(result.representation, result.method, *cells, f"{tn} {fp} / {fn} {tp}")
    return table


def _contrast(frame: Metrics, video: Metrics) -> Table:
    """Side by side; ROC-AUC does not depend on the class balance of the test sets (by-video ones are not
    balanced), so its gap is the fair measure of what frames of already-seen videos add."""
    table = Table(
        title="by frame (the paper's protocol) against by video (people and rooms never seen in training)",
        title_justify="left",
    )
    columns = ["representation", "method", "accuracy by frame", "accuracy by video", "ROC-AUC by frame"]
    for column in [*columns, "ROC-AUC by video", "AUC gap"]:
        table.add_column(column)
    for by_frame, by_video in zip(frame.results, video.results, strict=True):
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
