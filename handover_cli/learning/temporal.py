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
    `missing_s` seconds, then evidence again (their probability, 0 by the rule: the object is gone).
    `update` returns (smoothed probability or None when the method does not smooth values, decision 0/1)."""

    def __init__(self, config: SmoothingConfig):
        self.config = config
        self._ema: float | None = None
        self._time: float | None = None  # of the last frame with evidence
        self._state = 0
        self._run = 0
        self._run_start: float | None = None
        self._absent_since: float | None = None  # the first frame of the current run without evidence

    def update(
        self, probability: float, time_s: float | None = None, evidence: bool = True
    ) -> tuple[float | None, int]:
        config = self.config
        if evidence:
            self._absent_since = None
        else:
            evidence = self._gone(time_s)
        if config.method == "ema":
            if evidence:
                alpha = self._alpha(time_s)
                self._ema = probability if self._ema is None else alpha * probability + (1.0 - alpha) * self._ema
                self._time = time_s
            return self._ema, int(self._ema is not None and self._ema >= config.threshold)
        if config.method == "hysteresis":
            if evidence:
                self._hysteresis(probability, time_s)
            return None, self._state
        return None, int(probability >= config.threshold)

    def _gone(self, time_s: float | None) -> bool:
        """Whether the object has been missing for `missing_s` seconds or more (since the first frame of this
        absence): too long for a detector's miss, so its absence is evidence."""
        if self._absent_since is None:
            self._absent_since = time_s
        return time_s is not None and time_s - self._absent_since >= self.config.missing_s - TIME_SLACK

    def _alpha(self, time_s: float | None) -> float:
        tau = self.config.ema_tau
        if tau is None or self._time is None:
            return self.config.ema_alpha
        return 1.0 - math.exp(-max(0.0, time_s - self._time) / tau)

    def _hysteresis(self, probability: float, time_s: float | None) -> None:
        config = self.config
        switching = probability < config.off if self._state else probability >= config.on
        if not switching:
            self._run, self._run_start = 0, None
            return
        self._run += 1
        self._run_start = time_s if self._run_start is None else self._run_start
        if config.min_duration is None:
            held = self._run >= config.min_frames
        else:
            held = time_s - self._run_start >= config.min_duration - TIME_SLACK
        if held:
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
