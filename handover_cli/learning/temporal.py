"""Per-video smoothing of handover probabilities, and the onset events a robot acts on.

Everything here is causal: a frame's smoothed value and decision depend only on that frame and the ones
before it, so a live stream and a stored video give the same decisions and events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from handover_cli.config import SmoothingConfig
from handover_cli.learning.timeline import TIME_SLACK


class Smoother:
    """One video's smoothing state. Feed probabilities in frame order, each with its frame's time and whether the
    frame holds evidence (a detected object, under the no-object rule); frames without are missing evidence for
    `missing_s` seconds, then evidence again (probability 0 by the rule, the object gone, from the moment the
    `missing_s` are up).
    Holds and `missing_s` measure time, each frame standing for its own step since the frame before it (known when
    it arrives, as in `windows.own_step`): a run of frames covers the sum of their steps, so a signal at 3 fps and
    the same signal with each frame repeated at 30 fps switch within one original frame of each other.
    `update` returns (smoothed probability or None when the method does not smooth values, decision 0/1)."""

    def __init__(self, config: SmoothingConfig, ramps: bool = False):
        self.config = config
        # the values move continuously between frames (window means in seconds): a hold begins where the value
        # crossed its threshold inside a frame's span; else each value is a step held over its frame's span
        self.ramps = ramps
        self._ema: float | None = None
        self._time: float | None = None  # of the last frame with evidence
        self._state = 0
        self._run = 0  # frames in the current run (over frames)
        self._run_start: float | None = None
        self._absent_since: float | None = None  # the first frame of the current run without evidence
        self._last: float | None = None  # the time of the frame before, evidence or not
        self._before: float | None = None  # the value of the last frame with evidence: a gap holds it
        self._before_weight = 1.0  # and the time its window's evidence stood for

    def update(
        self, probability: float, time_s: float | None = None, evidence: bool = True, weight: float = 1.0
    ) -> tuple[float | None, int]:
        """`weight`: with ramps, the time the evidence in this frame's window stands for (`windows.evidence_weight`),
        so the mean's path between frames is followed as its numerator and denominator move, each linearly."""
        config = self.config
        step = 0.0 if time_s is None or self._last is None else max(0.0, time_s - self._last)
        self._last = time_s
        start, before = time_s, self._before if self.ramps else None
        held_until = None  # without evidence, the last value holds over the span, up to here
        if evidence:
            self._absent_since = None
        elif evidence := self._gone(time_s, step):
            # the object counts as gone from the moment `missing_s` is up, a step to 0 (no ramp to it)
            start, before = max(time_s, self._absent_since + config.missing_s), None
            held_until = start
        elif time_s is not None:
            held_until = time_s + step
        if config.method == "ema":
            if evidence:
                alpha = self._alpha(time_s)
                self._ema = probability if self._ema is None else alpha * probability + (1.0 - alpha) * self._ema
                self._time = time_s
            return self._ema, int(self._ema is not None and self._ema >= config.threshold)
        if config.method == "hysteresis":
            if evidence and config.min_duration is None:
                self._counted(probability)
            elif config.min_duration is not None and held_until is not None and self._run_start is not None:
                # a run met its hold while the detector missed the object: the last value held
                if self._held(held_until):
                    self._switch()
            if evidence and config.min_duration is not None:
                # a video's first frame's window has no time; at this span's start it has stood for the step
                before_weight = step if self._before_weight is None else self._before_weight
                self._timed(probability, before, (start, time_s + step), (before_weight, weight))
            if evidence:
                self._before, self._before_weight = probability, weight if step else None
            return None, self._state
        return None, int(probability >= config.threshold)

    def _gone(self, time_s: float | None, step: float) -> bool:
        """Whether the object has been missing for `missing_s` seconds or more (from the first frame of this
        absence to the end of this frame's step): too long for a detector's miss, so its absence is evidence."""
        if self._absent_since is None:
            self._absent_since = time_s
        return time_s is not None and time_s + step - self._absent_since >= self.config.missing_s - TIME_SLACK

    def _alpha(self, time_s: float | None) -> float:
        tau = self.config.ema_tau
        if tau is None or self._time is None:
            return self.config.ema_alpha
        return 1.0 - math.exp(-max(0.0, time_s - self._time) / tau)

    def _counted(self, probability: float) -> None:
        """Hysteresis over frames: `min_frames` in a row switch."""
        if not self._holds(probability):
            self._run = 0
            return
        self._run += 1
        if self._run >= self.config.min_frames:
            self._switch()

    def _timed(
        self, value: float, before: float | None, span: tuple[float, float], weights: tuple[float, float]
    ) -> None:
        """Hysteresis over time, over this frame's span (start, end): the value held there, or with `before`
        (ramps) moving from it to `value` (a mean whose numerator and denominator, `weights` times it, move
        linearly). A run holds from the moment its condition began, so
        every frame rate of the same signal switches at the same moment, each at the first frame whose span
        reaches it."""
        start, end = span
        if self._holds(value):
            if self._run_start is None:
                began = before is None or self._holds(before)
                self._run_start = start if began else self._crossing(before, value, span, weights)
            if self._held(end):
                self._switch()
            return
        if self._run_start is not None and before is not None and self._holds(before):
            ended = self._crossing(before, value, span, weights)
            if self._held(ended):
                # it held long enough before it stopped inside this span: switch, and the other condition may begin
                self._switch()
                if self._holds(value):
                    self._run_start = self._crossing(before, value, span, weights)
                return
        self._run_start = None

    def _held(self, until: float) -> bool:
        """Whether the current run, lasting until `until`, meets the hold."""
        return until - self._run_start >= self.config.min_duration - TIME_SLACK

    def _holds(self, value: float) -> bool:
        """Whether `value` is on the way to switching: below `off` while on, at or above `on` while off."""
        return value < self.config.off if self._state else value >= self.config.on

    def _crossing(self, before: float, value: float, span: tuple[float, float], weights: tuple[float, float]) -> float:
        """When the mean, from `before` at the span's start to `value` at its end, crossed the threshold: where
        weight x (mean - threshold), linear over the span, is 0."""
        threshold = self.config.off if self._state else self.config.on
        gap_before, gap = weights[0] * (before - threshold), weights[1] * (value - threshold)
        part = gap_before / (gap_before - gap) if gap != gap_before else 1.0
        return span[0] + min(1.0, max(0.0, part)) * (span[1] - span[0])

    def _switch(self) -> None:
        self._state, self._run, self._run_start = 1 - self._state, 0, None


def model_rule(config) -> SmoothingConfig:
    """The decision rule a model's config carries (`train` chose it, or was given it); per frame for one without."""
    rule = getattr(config, "smoothing", None)
    return rule if isinstance(rule, SmoothingConfig) else SmoothingConfig()


def describe(config: SmoothingConfig) -> str:
    """A decision rule in a few words, for tables."""
    if config.method == "ema":
        return f"ema tau {config.ema_tau:g} s" if config.ema_tau is not None else f"ema alpha {config.ema_alpha:g}"
    if config.method == "hysteresis":
        hold = f"{config.min_duration:g} s" if config.min_duration is not None else f"{config.min_frames} frames"
        return f"hysteresis {config.on:g}/{config.off:g} for {hold}"
    return "per frame"


def ema(probabilities: Sequence[float], alpha: float) -> list[float]:
    """The exponential moving average of one video's probabilities (EMA_0 = p_0)."""
    smoother = Smoother(SmoothingConfig(method="ema", ema_alpha=alpha))
    return [smoother.update(p)[0] for p in probabilities]


def hysteresis(probabilities: Sequence[float], on: float, off: float, min_frames: int) -> list[int]:
    """One video's decisions with two thresholds and a minimum run length (starts off)."""
    smoother = Smoother(SmoothingConfig(method="hysteresis", on=on, off=off, min_frames=min_frames))
    return [smoother.update(p)[1] for p in probabilities]


class OnsetDetector:
    """One video's decision edges: 0 -> 1 is `handover_start`, 1 -> 0 is `handover_end`. The state starts
    at 0, so a video whose first decision is 1 starts with an event; a video that ends while on gets no end."""

    def __init__(self, video_name: str):
        self.video_name = video_name
        self._state = 0

    def update(self, decision: int, frame: int, time_s: float | None) -> dict | None:
        if decision == self._state:
            return None
        self._state = decision
        event = "handover_start" if decision else "handover_end"
        return {"event": event, "time": time_s, "frame": frame, "video_name": self.video_name}


def onset_events(
    decisions: Sequence[int], frames: Sequence[int], times: Sequence[float | None], video_name: str
) -> list[dict]:
    """Every start/end event of one video's decisions (in frame order)."""
    detector = OnsetDetector(video_name)
    events = (detector.update(d, f, t) for d, f, t in zip(decisions, frames, times, strict=True))
    return [event for event in events if event is not None]
