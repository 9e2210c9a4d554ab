"""Decision windows (`--window W`): a frame's probability is the mean of the model's over that frame and the frames
before it in its video: W frames, or with W in seconds ("1.5s") the time-weighted mean over the last W seconds.
There each frame stands for the time until the next frame (the newest, whose next is not known yet, for its own
step since the frame before it: `own_step`), so a signal sampled at 3 fps and the same signal with each frame
repeated at 30 fps give the same mean at the end of each original frame, live included. Under the no-object rule
only frames with a detected object count (a frame with none stays 0: the paper's per-frame answer, and missing
evidence for the decision rule). Windows look back only, so a video, a store and a live camera give the same
numbers.

`--window auto` is chosen with the decision rule on streams of training videos (`learning/decisions.py`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from handover_cli.config import window_seconds
from handover_cli.learning.detections import has_object
from handover_cli.learning.inputs import lookback
from handover_cli.learning.timeline import TIME_SLACK
from handover_cli.schemas import FrameRecord, TrainConfig


def own_step(record: FrameRecord) -> float:
    """The time since the frame before `record` in its video (0 for its first): the span a frame whose next frame
    is not known yet stands for."""
    return 0.0 if record.previous is None else max(0.0, record.time_s - record.previous.time_s)


def in_window(record: FrameRecord, window: int | str) -> list[FrameRecord]:
    """`record` and the frames before it in its window (following `link_videos`), nearest first: in seconds, each
    frame whose span (until the next frame) reaches into the last W seconds of `record`'s own span."""
    seconds = window_seconds(window)
    if seconds is None:
        return lookback(record, window)
    start = _window_start(record, seconds)
    chain = [record]
    while (earlier := chain[-1].previous) is not None and chain[-1].time_s - start > TIME_SLACK:
        chain.append(earlier)
    return chain


def window_weights(record: FrameRecord, window: int | str) -> list[tuple[FrameRecord, float]]:
    """Each frame of `record`'s window with its weight: 1 each in frames; in seconds the part of its span inside
    the last W seconds (`record`'s own: its step, at most W)."""
    chain = in_window(record, window)
    seconds = window_seconds(window)
    if seconds is None:
        return [(r, 1.0) for r in chain]
    start = _window_start(record, seconds)
    later = zip(chain, chain[1:], strict=False)
    return [(record, min(own_step(record), seconds))] + [(r, nxt.time_s - max(r.time_s, start)) for nxt, r in later]


def _window_start(record: FrameRecord, seconds: float) -> float:
    """Where a window of `seconds` ending with `record`'s own span begins."""
    return record.time_s + own_step(record) - seconds


def evidence_weight(record: FrameRecord, window: int | str, no_object_rule: bool) -> float:
    """The time the frames that count in `record`'s window stand for (its mean's denominator; 1 over frames): with
    the mean it gives the mean's path between frames exactly where frames without evidence leave the window."""
    if window_seconds(window) is None:
        return 1.0
    return sum(weight for r, weight in window_weights(record, window) if is_evidence(r, no_object_rule))


def is_evidence(record: FrameRecord, no_object_rule: bool) -> bool:
    """Whether a frame tells the decision rule anything: under the no-object rule a frame without a detected
    object is missing evidence (its probability is 0 by the rule, not by what the person does)."""
    return has_object(record) or not no_object_rule


def oldest_needed(record: FrameRecord, config: TrainConfig) -> FrameRecord:
    """The earliest frame the model still reads when classifying `record`: its window's first frame, and that
    frame's own context."""
    return lookback(in_window(record, getattr(config, "window", 1))[-1], getattr(config, "context", 0) + 1)[-1]


def window_means(
    records: Sequence[FrameRecord], window: int | str, probability: dict[int, float], no_object_rule: bool
) -> np.ndarray:
    """float32 [n]: each record's windowed probability from `probability` (id(record) -> p), weighted by
    `window_weights`; frames missing from it (not predicted) are left out of the windows. A window of no time (a
    video's first frame) is its frames' plain mean."""
    out = np.zeros(len(records), dtype=np.float32)
    for row, record in enumerate(records):
        if no_object_rule and not has_object(record):
            continue
        kept = [
            (probability[id(r)], weight)
            for r, weight in window_weights(record, window)
            if id(r) in probability and (has_object(r) or not no_object_rule)
        ]
        if not kept:
            continue
        values, weights = np.asarray(kept, dtype=np.float64).T
        total = weights.sum()
        out[row] = values @ weights / total if total > 0 else values.mean()
    return out


# Probabilities kept per record object, so a stream fed a frame at a time asks the model once per frame, not
# once per frame and window (the entry holds the record, so its id is not reused while it is kept).
CACHED_RECORDS = 4096


class WindowedPredictor:
    """A fitted predictor whose probabilities are window means; it saves as the predictor it wraps, whose
    config holds the window."""

    def __init__(self, base):
        self.base = base
        self.history, self.decision = base.history, base.decision
        self._cache: dict[int, tuple[FrameRecord, float]] = {}

    def __getattr__(self, name: str):
        return getattr(self.base, name)

    def predict_proba(self, records: Sequence[FrameRecord]) -> np.ndarray:
        window = self.base.config.window
        everyone = {id(record): record for record in records}
        for record in records:
            for earlier in in_window(record, window)[1:]:
                everyone.setdefault(id(earlier), earlier)
        return window_means(records, window, self._probabilities(everyone), self.base.config.no_object_rule)

    def predict_within(self, records: Sequence[FrameRecord]) -> np.ndarray:
        """As `predict_proba`, but each window holds only frames of `records`: a by-frame test set's windows never
        reach the training frames between its frames (their in-sample probabilities would leak the labels)."""
        everyone = {id(record): record for record in records}
        return window_means(records, self.base.config.window, self._probabilities(everyone), self.config.no_object_rule)

    def _probabilities(self, everyone: dict[int, FrameRecord]) -> dict[int, float]:
        rows = [record for key, record in everyone.items() if key not in self._cache]
        probabilities = self.base.predict_proba(rows) if rows else np.zeros(0, dtype=np.float32)
        self._cache.update((id(record), (record, float(p))) for record, p in zip(rows, probabilities, strict=True))
        by_id = {key: self._cache[key][1] for key in everyone}
        while len(self._cache) > CACHED_RECORDS:
            del self._cache[next(iter(self._cache))]
        return by_id


def windowed(predictor):
    """`predictor` with its config's window applied (itself when the window is 1)."""
    return WindowedPredictor(predictor) if predictor.config.window != 1 else predictor
