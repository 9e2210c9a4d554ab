"""Scoring a predictor on labelled frames, and summarising scores over splits."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import rankdata
from sklearn.metrics import accuracy_score, confusion_matrix, f1_score, precision_score, recall_score, roc_auc_score

from handover_cli.config import SmoothingConfig
from handover_cli.learning.features import object_mask
from handover_cli.schemas import FrameRecord, Interval, MetricValues, SplitMetrics, TrainConfig, VideoResult

METRIC_NAMES = ("accuracy", "precision", "recall", "f1", "roc_auc")
# rule: the paper's protocol (the authors relabel no-object frames 0 before splitting, test set included);
# stored: end to end, a handover whose object the detector missed is a miss.
SCORINGS = ("rule", "stored")
BOOTSTRAP_RESAMPLES = 1000


def metric_values(labels: np.ndarray, probabilities: np.ndarray, threshold: float = 0.5) -> dict[str, Any]:
    """accuracy, precision, recall, f1 (positive class 1, 0 when undefined), roc_auc (None with one class),
    confusion [[tn, fp], [fn, tp]] and n_test, as plain Python numbers."""
    labels = np.asarray(labels, dtype=int)
    decisions = (np.asarray(probabilities) >= threshold).astype(int)
    both_classes = len(np.unique(labels)) == 2
    return {
        "accuracy": float(accuracy_score(labels, decisions)) if len(labels) else 0.0,
        "precision": float(precision_score(labels, decisions, zero_division=0)),
        "recall": float(recall_score(labels, decisions, zero_division=0)),
        "f1": float(f1_score(labels, decisions, zero_division=0)),
        "roc_auc": float(roc_auc_score(labels, probabilities)) if both_classes else None,
        "confusion": confusion_matrix(labels, decisions, labels=[0, 1]).tolist(),
        "n_test": len(labels),
    }


def record_labels(records: Sequence[FrameRecord], scoring: str = "stored") -> np.ndarray:
    """The truth under `scoring`: the stored labels, or (rule) 0 wherever no object was detected."""
    labels = np.asarray([record.label for record in records], dtype=int)
    return np.where(object_mask(records), labels, 0) if scoring == "rule" else labels


def pooled_values(labels: np.ndarray, probabilities: np.ndarray, threshold: float) -> MetricValues:
    values = metric_values(labels, probabilities, threshold)
    return MetricValues(**{name: values[name] for name in METRIC_NAMES})


def per_video(videos: np.ndarray, labels: np.ndarray, probabilities: np.ndarray, threshold: float) -> list[VideoResult]:
    results = []
    for video in sorted(set(videos.tolist())):
        members = videos == video
        truth, scores = labels[members], probabilities[members]
        results.append(
            VideoResult(
                video=video,
                n=int(members.sum()),
                label_share=float(truth.mean()),
                accuracy=float(((scores >= threshold) == truth).mean()),
                mean_probability=float(scores.mean()),
            )
        )
    return results


def rank_auc(labels: np.ndarray, scores: np.ndarray) -> float | None:
    """ROC-AUC as the Mann-Whitney statistic (ties count half), as roc_auc_score gives, at a fraction of its
    cost; None with one class."""
    positives = int(labels.sum())
    negatives = len(labels) - positives
    if not positives or not negatives:
        return None
    ranks = rankdata(scores)
    return float((ranks[labels == 1].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def video_bootstrap(
    videos: np.ndarray, labels: np.ndarray, probabilities: np.ndarray, threshold: float, seed: int
) -> Interval:
    """95 % percentile interval of pooled accuracy and ROC-AUC, drawing whole test videos with replacement."""
    names = sorted(set(videos.tolist()))
    members = [np.flatnonzero(videos == name) for name in names]
    rng = np.random.default_rng([seed, 2])
    accuracies, aucs = [], []
    correct = (probabilities >= threshold) == labels
    for _ in range(BOOTSTRAP_RESAMPLES):
        rows = np.concatenate([members[i] for i in rng.integers(0, len(names), len(names))])
        accuracies.append(correct[rows].mean())
        auc = rank_auc(labels[rows], probabilities[rows])
        if auc is not None:
            aucs.append(auc)
    bounds = [2.5, 97.5]
    return Interval(
        resamples=BOOTSTRAP_RESAMPLES,
        seed=seed,
        accuracy=[float(v) for v in np.percentile(accuracies, bounds)],
        roc_auc=[float(v) for v in np.percentile(aucs, bounds)] if aucs else [],
    )


def score(predictor, records: Sequence[FrameRecord], scoring: str = "stored") -> dict[str, Any]:
    """`metric_values` of `predictor` on labelled `records` under `scoring`, at the predictor's threshold."""
    labels = record_labels(records, scoring)
    return metric_values(labels, predictor.predict_proba(records), predictor.config.threshold)


def split_metrics(values: dict[str, Any], n_train: int, config: TrainConfig | None = None) -> SplitMetrics:
    """The split's scores, with the decision (window, rule) of the model `config` describes."""
    if config is None:
        return SplitMetrics(**values, n_train=n_train)
    rule = config.smoothing if isinstance(config.smoothing, SmoothingConfig) else None
    return SplitMetrics(**values, n_train=n_train, window=config.window, smoothing=rule)


def summarise(splits: Sequence[SplitMetrics]) -> tuple[MetricValues, MetricValues]:
    """Mean and standard deviation (ddof=1; 0 for one split) of each metric over (one or more) splits; ROC-AUC
    over the splits that have one, None if none has."""
    mean, std = {}, {}
    for name in METRIC_NAMES:
        values = np.asarray([getattr(split, name) for split in splits if getattr(split, name) is not None])
        mean[name] = float(values.mean()) if len(values) else None
        std[name] = float(values.std(ddof=1)) if len(values) > 1 else (0.0 if len(values) else None)
    return MetricValues(**mean), MetricValues(**std)
