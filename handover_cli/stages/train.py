"""`handover train`: fit one classifier on a labelled feature store and save it as a run folder.

runs/NAME/ model.pt (checkpoint), config.json (RunConfig), metrics.json (TrainMetrics), curves.png.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.table import Table

from handover_cli.console import Reporter
from handover_cli.io.store import atomic_write_json, ensure_dir
from handover_cli.learning.decisions import TOO_FEW_VIDEOS, over_budget_line
from handover_cli.learning.features import check_fields
from handover_cli.learning.fitting import check_method, check_run_folder, fit_method, training_frames
from handover_cli.learning.metrics import score, split_metrics
from handover_cli.learning.streams import seconds_text
from handover_cli.learning.temporal import describe
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE
from handover_cli.perception.profiles import recorded_profile, recorded_setup
from handover_cli.render.plots import training_curves
from handover_cli.schemas import (
    ArtifactMeta,
    Decided,
    DecisionChoice,
    FeatureStore,
    RunConfig,
    SplitMetrics,
    TrainConfig,
    TrainMetrics,
    input_file,
)


def train(
    store_path: Path | Sequence[Path],
    out_dir: Path,
    config: TrainConfig,
    reporter: Reporter,
    frame_rate: float = DEFAULT_FRAME_RATE,
) -> TrainMetrics:
    """Fit on `store_path`, or on several stores (a base store and kept clips, `training_frames`)."""
    paths = [Path(store_path)] if isinstance(store_path, str | Path) else [Path(path) for path in store_path]
    store_path, out_dir = paths[0], Path(out_dir)
    check_run_folder(out_dir, "train")
    check_method(config.method)
    store, records, excluded = training_frames(paths, reporter, frame_rate, config.hard_negative_weight)
    check_fields(config.representation, records, str(store_path))
    ensure_dir(out_dir)
    predictor = fit_method(records, config, store_path, reporter)
    meta = _learnt_from(paths, store, len(records), excluded, frame_rate)
    # Scored before anything is written: a run that fails leaves no model.pt behind to be used.
    history = predictor.history
    held = set(history.val_keys)
    fitted = [record for record in records if record.key not in held]
    validation = [record for record in records if record.key in held]
    metrics = TrainMetrics(
        meta=_meta(paths, meta),
        representation=config.representation,
        method=config.method,
        n_excluded=excluded,
        epochs_run=len(history.train_loss),
        best_epoch=history.best_epoch,
        training=split_metrics(score(predictor, fitted), len(fitted), predictor.config),
        validation=split_metrics(score(predictor, validation), len(fitted), predictor.config) if validation else None,
        decision=predictor.decision,
    )
    predictor.save(out_dir)
    decided = Decided(window=predictor.config.window, smoothing=predictor.config.smoothing)
    atomic_write_json(out_dir / "config.json", RunConfig(train=config, decided=decided, meta=_meta(paths, meta)))
    atomic_write_json(out_dir / "metrics.json", metrics)
    if history.train_loss:
        training_curves(
            history.train_loss,
            history.val_loss,
            history.val_accuracy,
            history.best_epoch,
            out_dir / "curves.png",
            f"{config.method} on {config.representation} ({config.preset} preset)",
        )
    reporter.print(_summary(metrics, out_dir))
    if metrics.decision is not None:
        reporter.notice(decision_line(metrics.decision))
        over = over_budget_line(metrics.decision)
        if over is not None:
            reporter.notice(over)
    return metrics


def _learnt_from(paths: list[Path], store: FeatureStore, n_frames: int, excluded: int, frame_rate: float) -> dict:
    """What the run learnt from, as its config.json and metrics.json record it."""
    profile = recorded_profile(store.meta.config, [model.name for model in store.meta.models])
    return {
        "store": str(paths[0]),
        **({"clip_stores": [str(path) for path in paths[1:]]} if len(paths) > 1 else {}),
        "object_classes": list(store.meta.object_classes),
        # what made the detections it learnt from: predict warns when it meets another profile's
        "profile": profile,
        **recorded_setup(profile, store.meta.config),
        "perception_models": [model.name for model in store.meta.models],
        "n_frames": n_frames,
        "n_excluded": excluded,
        "frame_rate": frame_rate,
    }


def _meta(store_paths: Sequence[Path], config: dict) -> ArtifactMeta:
    return ArtifactMeta(config=config, inputs=[input_file(path) for path in store_paths])


def decision_line(choice: DecisionChoice) -> str:
    """What `train` chose for `predict` and live, and what it cost on the streams of the training videos."""
    rule = f"decision: window {choice.window}, {describe(choice.smoothing)}"
    inner = choice.inner
    if inner is None:
        return f"{rule} ({choice.unchosen or TOO_FEW_VIDEOS})"  # an older metrics.json says no why
    if choice.false_alarms_per_hour is None:
        how = f"chosen of {choice.candidates} on {inner.n_streams} streams of training videos (latency budget "
        how += f"{choice.latency_budget_s:g} s)"
    else:
        kept = "the fastest" if choice.within_budget else "the fewest false alarms"
        how = f"{kept} of {choice.candidates} on {inner.n_streams} streams of training videos (budget "
        how += f"{choice.false_alarms_per_hour:g} false alarms per hour)"
    return (
        f"{rule}; {how}: median onset {seconds_text(inner.onset.median_s)} "
        f"({seconds_text(inner.onset.fresh_median_s)} for offers it was off for), {inner.onset.misses} of "
        f"{inner.onset.n} offers missed, {inner.false_starts_per_minute:.2f} false starts per minute, off delay "
        f"{seconds_text(inner.offset.fresh_median_s)} for ends it was on for, {inner.offset.misses} of "
        f"{inner.offset.n} offer ends never followed"
    )


def _summary(metrics: TrainMetrics, out_dir: Path) -> Table:
    window = f", window {metrics.training.window}" if metrics.training.window else ""
    table = Table(title=f"{metrics.method} on {metrics.representation}{window} -> {out_dir}", title_justify="left")
    for column in ("part", "frames", "accuracy", "precision", "recall", "F1", "ROC-AUC", "tn fp / fn tp"):
        table.add_column(column)
    parts: list[tuple[str, SplitMetrics | None]] = [("training", metrics.training), ("validation", metrics.validation)]
    for name, part in parts:
        if part is None:
            continue
        auc = "-" if part.roc_auc is None else f"{part.roc_auc:.3f}"
        values = [f"{value:.3f}" for value in (part.accuracy, part.precision, part.recall, part.f1)]
        (tn, fp), (fn, tp) = part.confusion
        table.add_row(name, str(part.n_test), *values, auc, f"{tn} {fp} / {fn} {tp}")
    return table
