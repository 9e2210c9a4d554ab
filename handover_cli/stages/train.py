"""`handover train`: fit one classifier on a labelled feature store and save it as a run folder.

runs/NAME/ model.pt (checkpoint), config.json (RunConfig), metrics.json (TrainMetrics), curves.png.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.table import Table

from handover_cli.console import Reporter, plural
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import atomic_write_json, ensure_dir
from handover_cli.labels.book import open_store
from handover_cli.learning.decisions import TOO_FEW_VIDEOS, over_budget_line
from handover_cli.learning.features import check_fields
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.methods import CHECKPOINT, METHODS, Predictor
from handover_cli.learning.metrics import score, split_metrics
from handover_cli.learning.streams import seconds_text
from handover_cli.learning.temporal import describe
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE, check_frame_rate, fill_times, times_notice
from handover_cli.perception.profiles import realtime_setup, recorded_profile
from handover_cli.render.plots import training_curves
from handover_cli.schemas import (
    ArtifactMeta,
    Decided,
    DecisionChoice,
    FeatureStore,
    FrameRecord,
    RunConfig,
    SplitMetrics,
    TrainConfig,
    TrainMetrics,
    input_file,
)

# The file that marks a folder as each command's output: a folder holding one is refused as the other's -o, whose
# metrics.json would replace its own.
RUN_MARKS = {"train": CHECKPOINT, "eval": "splits.json"}


def check_run_folder(out_dir: Path, command: str) -> None:
    """Refuse an -o folder that holds another command's output (a folder of the command's own is written again)."""
    for other, mark in RUN_MARKS.items():
        if other != command and (out_dir / mark).exists():
            raise OutputError(f"{out_dir}: holds `handover {other}`'s {mark}; give {command} another -o folder")


def usable_frames(
    store_path: Path, reporter: Reporter, frame_rate: float = DEFAULT_FRAME_RATE
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """The store, its frames fit to learn from (status ok and labelled, each with a time: frame / `frame_rate`
    where the store has none), and how many were left out.
    Raises one clear line for an empty, failed, unlabelled or one-class store."""
    store, usable, excluded = _labelled_frames(store_path, reporter, frame_rate)
    _check_classes(usable, str(store_path))
    return store, usable, excluded


def _labelled_frames(
    store_path: Path, reporter: Reporter, frame_rate: float, required: bool = True
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """`usable_frames` without the check of classes; a store with no label is left out with a notice where not
    `required` (a kept clip nobody has marked yet)."""
    check_frame_rate(frame_rate)
    store = open_store(store_path, notice=reporter.notice)
    frames = store.frames
    if not frames:
        raise InputError(f"{store_path}: the store holds no frames; run `handover extract` on some frames first")
    ok = [record for record in frames if record.ok]
    link_videos(ok)  # unlabelled frames still give their successors temporal context
    if not ok:
        raise InputError(
            f"{store_path}: none of its {len(frames)} frames has status ok; fix the frames, re-run `handover extract`"
        )
    usable = [record for record in ok if record.label is not None]
    if not usable and not required:
        reporter.notice(f"{store_path}: no frame is labelled, left out; mark it with `handover label {store_path}`")
        return store, [], len(frames)
    if not usable:
        raise InputError(f"{store_path}: no frame is labelled; label frames with `handover label {store_path}` first")
    filled = fill_times(ok, frame_rate)
    if filled:
        reporter.notice(times_notice(str(store_path), filled, len(ok), frame_rate))
    excluded = len(frames) - len(usable)
    if excluded:
        reporter.notice(
            f"{store_path}: {excluded} of {len(frames)} frames left out "
            f"({len(frames) - len(ok)} with status not ok, {len(ok) - len(usable)} unlabelled)"
        )
    return store, usable, excluded


def _check_classes(usable: Sequence[FrameRecord], where: str) -> None:
    classes = {record.label for record in usable}
    if len(classes) < 2:
        (only,) = classes
        raise InputError(
            f"{where}: all {len(usable)} labelled frames have label {only}; "
            "label frames of both classes (1 = handover, 0 = not)"
        )


def training_frames(
    store_paths: Sequence[Path], reporter: Reporter, frame_rate: float, hard_negative_weight: float
) -> tuple[FeatureStore, list[FrameRecord], int]:
    """The first store and the frames to learn from of all of them: a base store and kept clips (`predict
    --keep-events`), whose frames labelled 0 weigh `hard_negative_weight`; a store after the first with no label is
    left out with a notice. A frame key in two stores is taken
    once, from the first, where its records agree (detections, time and label: overlapping clips); otherwise it
    is refused, naming both stores."""
    if len(store_paths) == 1:
        return usable_frames(store_paths[0], reporter, frame_rate)
    first, records, excluded = None, [], 0
    taken: dict[str, tuple[FrameRecord, Path]] = {}
    for index, path in enumerate(store_paths):
        store, usable, left = _labelled_frames(path, reporter, frame_rate, required=index == 0)
        first, excluded = first or store, excluded + left
        for record in usable:
            if record.key in taken:
                _check_same(record, path, *taken[record.key])
                continue
            if store.meta.clip is not None and record.label == 0:
                record.weight = hard_negative_weight
            taken[record.key] = (record, path)
            records.append(record)
    _check_classes(records, f"{store_paths[0]} and {plural(len(store_paths) - 1, 'more store')}")
    return first, records, excluded


def _check_same(record: FrameRecord, path: Path, earlier: FrameRecord, earlier_path: Path) -> None:
    mine, theirs = (r.model_dump(exclude={"file", "sha256"}) for r in (record, earlier))
    if mine != theirs:
        what = f"label {earlier.label} there" if record.label != earlier.label else "detections there"
        raise InputError(
            f"{path}: frame {record.key} is in {earlier_path} too, with {what}; train on one of them, or "
            f"clear it in one (`handover label {path} --ranges {record.video_name}:{record.frame}-{record.frame}=u`)"
        )


def fit_method(records: Sequence[FrameRecord], config: TrainConfig, store_path: Path, reporter: Reporter) -> Predictor:
    if config.method not in METHODS:
        raise InputError(f"unknown method {config.method!r}; choose from {', '.join(METHODS)}")
    return METHODS[config.method](records, config, Path(store_path).parent, reporter)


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
    store, records, excluded = training_frames(paths, reporter, frame_rate, config.hard_negative_weight)
    check_fields(config.representation, records, str(store_path))
    ensure_dir(out_dir)
    predictor = fit_method(records, config, store_path, reporter)
    profile = recorded_profile(store.meta.config, [model.name for model in store.meta.models])
    meta = {
        "store": str(store_path),
        **({"clip_stores": [str(path) for path in paths[1:]]} if len(paths) > 1 else {}),
        "object_classes": list(store.meta.object_classes),
        # what made the detections it learnt from: predict warns when it meets another profile's
        "profile": profile,
        **(realtime_setup(store.meta.config) if profile == "realtime" else {}),
        "perception_models": [model.name for model in store.meta.models],
        "n_frames": len(records),
        "n_excluded": excluded,
        "frame_rate": frame_rate,
    }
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
