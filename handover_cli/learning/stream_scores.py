"""The stream protocol's headline scores, which a rule cannot game by staying on, staying off or toggling, and
their 95 % intervals by bootstrap over source recordings.

- an offer is a **hit** when a `handover_start` falls inside it no later than `tolerance_s` after it begins; an
  offer the decision was already on for is no hit (no start marks it);
- **precision** is hits over the starts judged: every other start (a false start, a late or a second start in one
  offer) costs; **recall** is hits over offers;
- the **time on without an offer** is the share of label-0 seconds decided 1 (what a rule that stays on after a
  false start pays);
- the **score** is the event F1 times (1 - that share): never on has recall 0, always on starts once per stream,
  before the offer (recall 0), and toggling pays in precision and time on.

Replicated streams share their recordings, so a figure rests on the distinct recordings: each is drawn with
replacement with everything it holds in every stream (its offers, its label-0 seconds, the starts on its frames).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from handover_cli.schemas import EventScores, StreamOutcome

# A start within 1.5 s of an offer's beginning is a hit: the decision choice's latency budget, a little above the
# 1.2 s a person takes to hand an object to another.
EVENT_TOLERANCE_S = 1.5
RESAMPLES = 1000
FIGURES = (
    "score",
    "precision",
    "recall",
    "negative_on_fraction",
    "false_alarms_per_minute",
    "miss_rate",
    "fresh_onset_median_s",
)


@dataclass
class Recording:
    """One source recording's share of every stream that holds it."""

    offers: int = 0
    hits: int = 0
    misses: int = 0
    never_off: int = 0
    fresh: list[float] = field(default_factory=list)
    starts: int = 0
    false_starts: int = 0
    negative_s: float = 0.0
    negative_on_s: float = 0.0
    replicas: int = 0


def recordings(outcomes: Sequence[StreamOutcome], tolerance_s: float) -> dict[str, Recording]:
    """Each source recording's offers (those of its frames), ends never followed and tallies, pooled."""
    out: dict[str, Recording] = defaultdict(Recording)
    for outcome in outcomes:
        for t in outcome.transitions:
            mine = out[t.video]
            if t.kind == "offset":
                mine.never_off += t.delay_s is None
                continue
            mine.offers += 1
            mine.hits += t.start_s is not None and t.start_s <= tolerance_s
            mine.misses += t.delay_s is None
            if t.delay_s is not None and not t.already:
                mine.fresh.append(t.delay_s)
        for tally in outcome.tallies:
            mine = out[tally.video]
            mine.starts += tally.starts
            mine.false_starts += tally.false_starts
            mine.negative_s += tally.negative_s
            mine.negative_on_s += tally.negative_on_s
            mine.replicas += 1
    return dict(out)


def _figures(parts: Sequence[Recording], weights: np.ndarray) -> dict[str, float | None]:
    def total(name: str) -> float:
        return float(sum(w * getattr(r, name) for r, w in zip(parts, weights, strict=True)))

    offers, hits, starts, negative_s = total("offers"), total("hits"), total("starts"), total("negative_s")
    precision = hits / starts if starts else 0.0
    recall = hits / offers if offers else 0.0
    on = total("negative_on_s") / negative_s if negative_s else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    fresh = [d for r, w in zip(parts, weights, strict=True) for d in r.fresh * int(w)]
    minutes = negative_s / 60
    return {
        "score": f1 * (1 - on),
        "precision": precision,
        "recall": recall,
        "negative_on_fraction": on,
        "false_alarms_per_minute": (total("false_starts") + total("never_off")) / minutes if minutes else 0.0,
        "miss_rate": total("misses") / offers if offers else 0.0,
        "fresh_onset_median_s": float(np.median(fresh)) if fresh else None,
    }


def event_scores(
    outcomes: Sequence[StreamOutcome], tolerance_s: float = EVENT_TOLERANCE_S, resamples: int = 0, seed: int = 0
) -> EventScores:
    """The headline scores of `outcomes` pooled; with `resamples`, their intervals over recordings."""
    by_video = recordings(outcomes, tolerance_s)
    parts = [by_video[name] for name in sorted(by_video)]
    figures = _figures(parts, np.ones(len(parts)))
    intervals: dict[str, list[float]] = {}
    if resamples and parts:
        rng = np.random.default_rng([seed, 28])
        drawn: dict[str, list[float]] = defaultdict(list)
        for _ in range(resamples):
            weights = np.bincount(rng.integers(0, len(parts), len(parts)), minlength=len(parts))
            for name, value in _figures(parts, weights).items():
                if value is not None:
                    drawn[name].append(value)
        intervals = {name: [round(float(v), 6) for v in np.percentile(drawn[name], [2.5, 97.5])] for name in drawn}
    rounded = {name: None if value is None else round(value, 6) for name, value in figures.items()}
    return EventScores(
        tolerance_s=tolerance_s,
        offers=sum(r.offers for r in parts),
        hits=sum(r.hits for r in parts),
        starts=sum(r.starts for r in parts),
        offer_recordings=sum(1 for r in parts if r.offers),
        distinct_negative_minutes=round(sum(r.negative_s / r.replicas for r in parts if r.replicas) / 60, 6),
        recordings=len(parts),
        intervals=intervals,
        resamples=resamples if intervals else 0,
        **rounded,
    )
