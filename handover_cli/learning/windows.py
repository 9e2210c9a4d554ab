"""Decision windows (`--window W`): a frame's probability is the mean of the model's over that frame and the
W - 1 frames before it in its video (under the no-object rule, the frames with a detected object; a frame with
none stays 0). It looks back only, so a video, a store and a live camera give the same numbers.

`--window auto` picks W from WINDOWS on the training frames alone: whole training videos are held out in turn,
and the W whose windowed out-of-fold probabilities have the lowest Brier score wins (the smaller on a tie).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.learning.detections import has_object
from handover_cli.learning.features import training_labels
from handover_cli.learning.inputs import lookback
from handover_cli.learning.splits import n_videos, video_splits
from handover_cli.schemas import FrameRecord, TrainConfig

WINDOWS = (1, 5, 10, 20, 40)
INNER_FOLDS = 5
# Fewer training videos than this: too few to hold whole videos out, so auto means no window.
MIN_VIDEOS = 3

# A method's fit: (records, config, store_dir, reporter) -> its predictor
MethodFit = Callable[[Sequence[FrameRecord], TrainConfig, Path, Reporter], object]


def window_means(
    records: Sequence[FrameRecord], window: int, probability: dict[int, float], no_object_rule: bool
) -> np.ndarray:
    """float32 [n]: each record's windowed probability from `probability` (id(record) -> p); frames missing from
    it (not predicted) are left out of the windows."""
    out = np.zeros(len(records), dtype=np.float32)
    for row, record in enumerate(records):
        if no_object_rule and not has_object(record):
            continue
        values = [
            probability[id(r)]
            for r in lookback(record, window)
            if id(r) in probability and (has_object(r) or not no_object_rule)
        ]
        out[row] = np.mean(values) if values else 0.0
    return out


# Probabilities kept per record object, so a stream fed a frame at a time asks the model once per frame, not
# once per frame and window (the entry holds the record, so its id is not reused while it is kept).
CACHED_RECORDS = 4096


class WindowedPredictor:
    """A fitted predictor whose probabilities are window means; it saves as the predictor it wraps, whose
    config holds the window."""

    def __init__(self, base):
        self.base = base
        self._cache: dict[int, tuple[FrameRecord, float]] = {}

    def __getattr__(self, name: str):
        return getattr(self.base, name)

    def predict_proba(self, records: Sequence[FrameRecord]) -> np.ndarray:
        window = self.base.config.window
        everyone = {id(record): record for record in records}
        for record in records:
            for earlier in lookback(record, window)[1:]:
                everyone.setdefault(id(earlier), earlier)
        rows = [record for key, record in everyone.items() if key not in self._cache]
        probabilities = self.base.predict_proba(rows) if rows else np.zeros(0, dtype=np.float32)
        self._cache.update((id(record), (record, float(p))) for record, p in zip(rows, probabilities, strict=True))
        by_id = {key: self._cache[key][1] for key in everyone}
        while len(self._cache) > CACHED_RECORDS:
            del self._cache[next(iter(self._cache))]
        return window_means(records, window, by_id, self.base.config.no_object_rule)


def windowed(predictor):
    """`predictor` with its config's window applied (itself when the window is 1)."""
    return WindowedPredictor(predictor) if predictor.config.window > 1 else predictor


def fit_windowed(
    records: Sequence[FrameRecord], config: TrainConfig, fit: MethodFit, store_dir: Path, reporter: Reporter
):
    """Fit with `fit` and `config.window`, choosing the window first when it is "auto"."""
    window = choose_window(records, config, fit, store_dir) if config.window == "auto" else config.window
    return windowed(fit(records, config.model_copy(update={"window": window}), store_dir, reporter))


def choose_window(records: Sequence[FrameRecord], config: TrainConfig, fit: MethodFit, store_dir: Path) -> int:
    """The window of WINDOWS with the lowest Brier score on out-of-fold probabilities over whole training videos;
    1 when there are too few videos, or when a held-out part leaves one class only."""
    if n_videos(records) < MIN_VIDEOS:
        return 1
    by_key = {record.key: record for record in records}
    inner = config.model_copy(update={"window": 1})
    probability: dict[int, float] = {}
    for split in video_splits(records, min(INNER_FOLDS, n_videos(records)), config.seed):
        held = [by_key[key] for key in split.test]
        try:
            model = fit([by_key[key] for key in split.train], inner, store_dir, QUIET)
        except InputError:
            return 1
        probability.update(zip(map(id, held), map(float, model.predict_proba(held)), strict=True))
    labels = training_labels(records, config.no_object_rule)
    briers = [
        float(np.mean((window_means(records, window, probability, config.no_object_rule) - labels) ** 2))
        for window in WINDOWS
    ]
    return WINDOWS[int(np.argmin(briers))]
