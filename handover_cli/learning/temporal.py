"""Per-video smoothing of handover probabilities, and the onset events a robot acts on.

Everything here is causal: a frame's smoothed value and decision depend only on that frame and the ones
before it, so a live stream and a stored video give the same decisions and events.
"""

from __future__ import annotations

from collections.abc import Sequence

from handover_cli.config import SmoothingConfig


class Smoother:
    """One video's smoothing state. Feed probabilities in frame order; `update` returns
    (smoothed probability or None when the method does not smooth values, decision 0/1)."""

    def __init__(self, config: SmoothingConfig):
        self.config = config
        self._ema: float | None = None
        self._state = 0
        self._run = 0

    def update(self, probability: float) -> tuple[float | None, int]:
        config = self.config
        if config.method == "ema":
            previous = probability if self._ema is None else self._ema
            self._ema = config.ema_alpha * probability + (1.0 - config.ema_alpha) * previous
            return self._ema, int(self._ema >= config.threshold)
        if config.method == "hysteresis":
            switching = probability < config.off if self._state else probability >= config.on
            self._run = self._run + 1 if switching else 0
            if self._run >= config.min_frames:
                self._state, self._run = 1 - self._state, 0
            return None, self._state
        return None, int(probability >= config.threshold)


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
