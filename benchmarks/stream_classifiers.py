"""Classifier variants tried against issue 17's false starts, none kept: the stream table (`handover eval
--split-by stream`) on kwan2020 with the default decision choice, the classifier changed.

    .venv/bin/python benchmarks/stream_classifiers.py [--store PATH] [--seeds 0 1 2] [--only LABEL ...]

Each variant patches the default method (`geometry` / hgb) for the length of its cells and is otherwise the
defaults: every fold's window and rule chosen on inner streams of its training videos, its test videos spliced and
classified through `PredictSession`. The columns are benchmarks/streams.py's. About 100 s a cell on 2 cores.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import torch
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.model_selection import GroupKFold
from streams import STORES, cell

from handover_cli.learning import methods, sklearn_methods
from handover_cli.learning.detections import (
    L_SHOULDER,
    L_WRIST,
    R_SHOULDER,
    R_WRIST,
    body_scale,
    box_centre,
    object_box,
    upper_body_points,
)
from handover_cli.learning.windows import in_window, oldest_needed
from handover_cli.session import classify

SMALL_TREES = {"max_leaf_nodes": 8, "min_samples_leaf": 50}
BAGS, BAG_FRACTION = 10, 0.7
STILLNESS_S = "2s"
WRISTS, SHOULDERS = [L_WRIST, R_WRIST], [L_SHOULDER, R_SHOULDER]
CLEAN_FOLDS, CLEAN_KEEP = 3, 0.5


def hgb(seed: int, **settings) -> HistGradientBoostingClassifier:
    """The default method's classifier, `settings` changed."""
    return HistGradientBoostingClassifier(
        **{**sklearn_methods.HGB_SETTINGS, **settings}, early_stopping=False, random_state=seed
    )


def _part(weights, rows):
    """The sample weights of `rows` (None: every frame weighs 1)."""
    return None if weights is None else weights[rows]


def fit_bagged(records, config, store_dir, reporter):
    """hgb fitted BAGS times, each on BAG_FRACTION of the training videos, as one predictor whose logit is the
    mean of theirs (the trees concatenated, their leaf values divided by the number of fits)."""
    del store_dir, reporter
    x, y, weights, names = sklearn_methods.fit_data(records, config)
    rng = np.random.default_rng(config.seed)
    videos = np.asarray([record.video_name for record in sklearn_methods.training_records(records, config)])
    distinct = sorted(set(videos))
    fitted = []
    for bag in range(BAGS):
        rows = np.isin(videos, rng.choice(distinct, size=round(BAG_FRACTION * len(distinct)), replace=False))
        if len(np.unique(y[rows])) < 2:
            continue
        with sklearn_methods.one_thread():
            model = hgb(config.seed + bag, **SMALL_TREES).fit(x[rows], y[rows], sample_weight=_part(weights, rows))
        fitted.append(sklearn_methods.tree_arrays(model))
    offsets = np.cumsum([0] + [len(arrays["leaf"]) for arrays in fitted[:-1]])
    merged = {
        name: np.concatenate([arrays[name] + offset for arrays, offset in zip(fitted, offsets, strict=True)])
        for name in ("roots", "left", "right")
    }
    for name in ("feature", "threshold", "missing_left", "leaf"):
        merged[name] = np.concatenate([arrays[name] for arrays in fitted])
    merged["value"] = np.concatenate([arrays["value"] for arrays in fitted]) / len(fitted)
    merged["baseline"] = np.asarray([np.mean([arrays["baseline"][0] for arrays in fitted])])
    return sklearn_methods.BoostedTreesPredictor(config, names, merged)


def fit_cleaned(records, config, store_dir, reporter):
    """hgb fitted on cleaned labels, as in multiple-instance learning: a positive video holds offers, not every frame
    of it is one. Out-of-fold probabilities (CLEAN_FOLDS folds by training video) rank each positive video's frames;
    the least offer-like (1 - CLEAN_KEEP) of them are dropped before the final fit, negatives all kept."""
    del store_dir, reporter
    fitted = sklearn_methods.training_records(records, config)
    x, y, weights, names = sklearn_methods.fit_data(records, config)
    videos = np.asarray([record.video_name for record in fitted])
    out_of_fold = np.full(len(y), np.nan)
    with sklearn_methods.one_thread():
        for train, test in GroupKFold(CLEAN_FOLDS).split(x, y, videos):
            if len(np.unique(y[train])) == 2:
                out_of_fold[test] = hgb(config.seed).fit(x[train], y[train]).predict_proba(x[test])[:, 1]
    keep = np.ones(len(y), dtype=bool)
    for video in np.unique(videos[y == 1]):
        rows = np.flatnonzero((videos == video) & (y == 1) & ~np.isnan(out_of_fold))
        if len(rows) >= 4:
            keep[rows[out_of_fold[rows] < np.quantile(out_of_fold[rows], 1 - CLEAN_KEEP)]] = False
    with sklearn_methods.one_thread():
        model = hgb(config.seed).fit(x[keep], y[keep], sample_weight=_part(weights, keep))
    return sklearn_methods.BoostedTreesPredictor(config, names, sklearn_methods.tree_arrays(model))


def stillness(record) -> list[float]:
    """How still the arms and object were over the last STILLNESS_S: the spread (standard deviation, in shoulder
    widths of the frame) of the wrists', the object's and the shoulders' positions and of the object's size, and
    how much larger the object is now than on average."""
    seen = []
    for frame in in_window(record, STILLNESS_S):
        points = upper_body_points(frame)
        if points is not None:
            detection = frame.keypoint_detection
            seen.append((points, body_scale(points, detection.pred_boxes[detection.selected]), object_box(frame)))
    if len(seen) < 2:
        return [0.0] * 5
    scale = seen[0][1]
    wrists = np.asarray([points[WRISTS].ravel() for points, _, _ in seen]) / scale
    shoulders = np.asarray([points[SHOULDERS].ravel() for points, _, _ in seen]) / scale
    boxes = [box for _, _, box in seen if box is not None]
    centres = np.asarray([box_centre(box) for box in boxes]) / scale
    sizes = [np.sqrt((box[2] - box[0]) * (box[3] - box[1])) / s for _, s, box in seen if box is not None]
    spread = float(centres.std(axis=0).mean()) if len(boxes) >= 2 else 0.0
    size_spread, growth = (float(np.std(sizes)), sizes[0] - float(np.mean(sizes))) if len(sizes) >= 2 else (0.0, 0.0)
    return [float(wrists.std(axis=0).mean()), spread, size_spread, growth, float(shoulders.std(axis=0).mean())]


ORIGINAL_INPUTS = sklearn_methods.classifier_inputs  # before `still` patches it


def inputs_with_stillness(records, config):
    x, names = ORIGINAL_INPUTS(records, config)
    extra = np.asarray([stillness(record) for record in records], dtype=np.float32).reshape(len(records), 5)
    return np.concatenate([x, extra], axis=1), names


def needed_with_stillness(record, config):
    """PredictSession keeps the frames the window needs; stillness needs STILLNESS_S of them too."""
    a, b = oldest_needed(record, config), in_window(record, STILLNESS_S)[-1]
    return a if a.time_s <= b.time_s else b


@contextlib.contextmanager
def small_trees():
    with mock.patch.dict(sklearn_methods.HGB_SETTINGS, SMALL_TREES):
        yield


@contextlib.contextmanager
def bagged():
    with mock.patch.dict(methods.BARE_FITS, {"hgb": fit_bagged}):
        yield


@contextlib.contextmanager
def cleaned():
    with mock.patch.dict(methods.BARE_FITS, {"hgb": fit_cleaned}):
        yield


@contextlib.contextmanager
def still():
    with (
        mock.patch.object(sklearn_methods, "classifier_inputs", inputs_with_stillness),
        mock.patch.object(classify, "oldest_needed", needed_with_stillness),
    ):
        yield


VARIANTS = {
    "defaults (geometry / hgb)": contextlib.nullcontext,
    "hgb, at most 8 leaves of at least 50 frames": small_trees,
    f"hgb bagged: {BAGS} fits on {BAG_FRACTION:.0%} of the training videos, small trees": bagged,
    f"geometry + stillness over the last {STILLNESS_S}": still,
    f"hgb on cleaned labels: the top {CLEAN_KEEP:.0%} of each positive video's frames": cleaned,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=next((p for p in STORES if p.is_file()), STORES[0]))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--only", nargs="*", default=None, help="variant labels to run (default: all)")
    args = parser.parse_args()
    if not args.store.is_file():
        sys.exit(f"{args.store}: not found; run `handover datasets fetch kwan2020` first")
    print(f"kwan2020 ({args.store}), 5 by-video folds; CPU capability {torch.backends.cpu.get_cpu_capability()}\n")
    print("| variant | seed | onset median s | onset p90 s | missed offers | on before offer | onset median, off "
          "before s | false starts / min | off delay median s | never off | starts / stream | frame acc. "
          "| video 13 off s | by video acc. / AUC | window + rule (per fold) | s (wall, CPU) |")  # fmt: skip
    print("|" + " --- |" * 16)
    total = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        for label, patch in VARIANTS.items():
            if args.only is not None and label not in args.only:
                continue
            for seed in args.seeds:
                with patch():
                    row, _ = cell(args.store, Path(out) / f"{len(label)}-{seed}", 5, seed, {})
                print(f"| {label} | {seed} | {row} |", flush=True)
    print(f"\ntotal {time.perf_counter() - total:.0f} s")


if __name__ == "__main__":
    main()
