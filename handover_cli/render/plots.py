"""PNG plots for `train` and `eval`: training curves, ROC curves, confusion matrices.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend switch) and written
atomically.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from sklearn.metrics import roc_curve

from handover_cli.io.store import atomic_write_bytes


def _save(figure: Figure, path: Path) -> Path:
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)


def training_curves(
    train_loss: Sequence[float],
    val_loss: Sequence[float],
    val_accuracy: Sequence[float],
    best_epoch: int | None,
    path: Path,
    title: str,
) -> Path:
    """Loss per epoch (training and validation) and validation accuracy, with the kept epoch marked."""
    figure = Figure(figsize=(9, 3.6), layout="constrained")
    loss_ax, acc_ax = figure.subplots(1, 2)
    epochs = np.arange(1, len(train_loss) + 1)
    loss_ax.plot(epochs, train_loss, label="training")
    if len(val_loss):
        loss_ax.plot(epochs[: len(val_loss)], val_loss, label="validation")
        acc_ax.plot(epochs[: len(val_accuracy)], val_accuracy, color="tab:green")
    else:
        acc_ax.text(0.5, 0.5, "no validation part", ha="center", va="center", transform=acc_ax.transAxes)
    for ax in (loss_ax, acc_ax):
        if best_epoch is not None:
            ax.axvline(best_epoch, color="grey", linestyle="--", linewidth=1, label=f"kept (epoch {best_epoch})")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    loss_ax.set_ylabel("binary cross-entropy")
    loss_ax.legend()
    acc_ax.set_ylabel("validation accuracy")
    figure.suptitle(title)
    return _save(figure, path)


def roc_curves(curves: Sequence[tuple[str, np.ndarray, np.ndarray]], path: Path, title: str) -> Path:
    """One ROC curve per (name, labels, probabilities), the test predictions of all splits pooled."""
    figure = Figure(figsize=(5.2, 5), layout="constrained")
    ax = figure.subplots()
    ax.plot([0, 1], [0, 1], color="grey", linestyle=":", linewidth=1)
    for name, labels, probabilities in curves:
        if len(np.unique(labels)) < 2:
            continue
        fpr, tpr, _ = roc_curve(labels, probabilities)
        ax.plot(fpr, tpr, label=name)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right", fontsize="small")
    ax.set_title(title)
    return _save(figure, path)


def confusion_matrices(matrices: Sequence[tuple[str, np.ndarray]], path: Path, title: str) -> Path:
    """One panel per (name, [[tn, fp], [fn, tp]]) summed over splits, counts and row shares written in."""
    n = max(1, len(matrices))
    columns = min(n, 3)
    rows = (n + columns - 1) // columns
    figure = Figure(figsize=(3.4 * columns, 3.2 * rows), layout="constrained")
    axes = np.atleast_1d(figure.subplots(rows, columns)).ravel()
    for ax, (name, matrix) in zip(axes, matrices, strict=False):
        matrix = np.asarray(matrix)
        shares = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
        ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
        for (i, j), count in np.ndenumerate(matrix):
            colour = "white" if shares[i, j] > 0.5 else "black"
            ax.text(j, i, f"{count}\n{shares[i, j]:.0%}", ha="center", va="center", color=colour)
        ax.set_xticks([0, 1], ["no handover", "handover"])
        ax.set_yticks([0, 1], ["no handover", "handover"])
        ax.set_xlabel("predicted")
        ax.set_ylabel("labelled")
        ax.set_title(name, fontsize="small")
    for ax in axes[len(matrices) :]:
        ax.set_axis_off()
    figure.suptitle(title)
    return _save(figure, path)


def stream_traces(
    traces: Sequence[tuple[str, str, Sequence[float], Sequence[int], Sequence[float], Sequence[int], Sequence[int]]],
    path: Path,
    title: str,
) -> Path:
    """One panel per (name, subtitle, times, labels, probabilities, decisions, start positions): the labelled
    offer shaded, the probability `predict` wrote, its decision as a step, each `handover_start` marked."""
    figure = Figure(figsize=(9, 1.9 * max(1, len(traces)) + 0.6), layout="constrained")
    axes = np.atleast_1d(figure.subplots(max(1, len(traces)), 1, squeeze=False)).ravel()
    for ax, (name, subtitle, times, labels, probabilities, decisions, starts) in zip(axes, traces, strict=False):
        times = np.asarray(times, dtype=float)
        ax.fill_between(times, 0, np.asarray(labels, dtype=float), step="post", color="tab:green", alpha=0.15,
                        label="labelled handover", linewidth=0)  # fmt: skip
        ax.plot(times, probabilities, color="tab:blue", linewidth=1, label="probability")
        ax.step(times, np.asarray(decisions, dtype=float) * 0.96 + 0.02, where="post", color="tab:orange",
                linewidth=1.5, label="decision")  # fmt: skip
        for position in starts:
            ax.axvline(times[position], color="tab:red", linewidth=1, linestyle="--")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("P(handover)")
        ax.set_title(f"{name}: {subtitle}", fontsize="small", loc="left")
        ax.grid(alpha=0.3)
    axes[0].plot([], [], color="tab:red", linestyle="--", linewidth=1, label="handover_start")
    axes[0].legend(loc="upper left", fontsize="x-small", ncols=4)
    axes[-1].set_xlabel("stream time (s)")
    for ax in axes[len(traces) :]:
        ax.set_axis_off()
    figure.suptitle(title)
    return _save(figure, path)


def operating_points(
    curves: Sequence[tuple[str, Sequence[tuple[float, float, Sequence[float], float, Sequence[float]]]]],
    resolution_per_hour: float,
    path: Path,
    title: str,
) -> Path:
    """In the spirit of a DET curve: one curve per (name, points), each point (budget, false alarms per hour,
    its interval, miss rate, its interval), miss rate against false alarms per hour on a log axis, with a line at
    `resolution_per_hour` (one false alarm in the distinct minutes the figures rest on). A rate of 0 is drawn at a
    tenth of it."""
    figure = Figure(figsize=(7, 4.6), layout="constrained")
    ax = figure.subplots()
    for name, points in curves:
        x, xerr = _with_bars([(p[1], p[2]) for p in points], resolution_per_hour / 10)
        y, yerr = _with_bars([(p[3], p[4]) for p in points], 0.0)
        ax.errorbar(x, y, xerr=xerr, yerr=yerr, marker="o", capsize=3, linewidth=1, label=name)
        for budget, xi, yi in zip((p[0] for p in points), x, y, strict=True):
            ax.annotate(f"{budget:g}/h", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize="x-small")
    ax.axvline(resolution_per_hour, color="grey", linestyle=":", linewidth=1, label="one false alarm in the data")
    ax.set_xscale("log")
    ax.set_xlabel("false alarms per hour without an offer (outer streams; 95 % interval over recordings)")
    ax.set_ylabel("miss rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="x-small")
    ax.set_title(title, fontsize="small")
    return _save(figure, path)


def _with_bars(values: Sequence[tuple[float, Sequence[float]]], floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Values and their intervals (none: the value itself) as errorbar's distances below and above; 0 at `floor`."""
    value, low, high = (
        np.asarray(column, dtype=float)
        for column in zip(*((v, i[0] if i else v, i[1] if i else v) for v, i in values), strict=True)
    )
    value, low, high = (np.where(column > 0, column, floor) for column in (value, low, high))
    return value, np.vstack([np.clip(value - low, 0, None), np.clip(high - value, 0, None)])
