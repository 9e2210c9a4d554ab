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
Two models judged on the same streams are compared paired (`paired_changes`): each draw of recordings judges both,
so the change gets an interval of its own, narrower than the two figures' intervals side by side where the
recordings, not the models, make most of the spread.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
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
# How a paired comparison states each figure's change: a rate as after / before, a time as after - before.
CHANGES = {"false_alarms_per_minute": "ratio", "fresh_onset_median_s": "difference"}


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


@dataclass(frozen=True)
class Change:
    """One figure's change from a model to another on the same streams, with its paired 95 % interval."""

    figure: str
    kind: str  # ratio (after / before) or difference (after - before)
    value: float | None  # None where undefined: no fresh onset, or a ratio over 0
    interval: list[float]  # [low, high]; [] when not drawn
    resamples: int  # the draws in which it was defined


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


def _draws(n: int, resamples: int, seed: int) -> Iterator[np.ndarray]:
    """`resamples` draws of `n` recordings with replacement, each as how often each recording was drawn."""
    rng = np.random.default_rng([seed, 28])
    for _ in range(resamples if n else 0):
        yield np.bincount(rng.integers(0, n, n), minlength=n)


def _percentiles(values: Sequence[float]) -> list[float]:
    return [round(float(v), 6) for v in np.percentile(values, [2.5, 97.5])]


def event_scores(
    outcomes: Sequence[StreamOutcome], tolerance_s: float = EVENT_TOLERANCE_S, resamples: int = 0, seed: int = 0
) -> EventScores:
    """The headline scores of `outcomes` pooled; with `resamples`, their intervals over recordings."""
    by_video = recordings(outcomes, tolerance_s)
    parts = [by_video[name] for name in sorted(by_video)]
    figures = _figures(parts, np.ones(len(parts)))
    drawn: dict[str, list[float]] = defaultdict(list)
    for weights in _draws(len(parts), resamples, seed):
        for name, value in _figures(parts, weights).items():
            if value is not None:
                drawn[name].append(value)
    intervals = {name: _percentiles(values) for name, values in drawn.items()}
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


def _change(kind: str, before: float | None, after: float | None) -> float | None:
    if before is None or after is None:
        return None
    if kind == "ratio":
        return after / before if before else None
    return after - before


def paired_changes(
    before: Sequence[StreamOutcome],
    after: Sequence[StreamOutcome],
    changes: Mapping[str, str] = CHANGES,
    tolerance_s: float = EVENT_TOLERANCE_S,
    resamples: int = 0,
    seed: int = 0,
) -> dict[str, Change]:
    """Each figure of `changes` (name -> ratio or difference) from `before` to `after`, the same streams decided
    by two models; with `resamples`, intervals from draws of recordings each judging both models. A draw where the
    change is undefined (no fresh onset, or a ratio over 0) is left out: `resamples` counts those kept."""
    first, second = recordings(before, tolerance_s), recordings(after, tolerance_s)
    names = sorted(first.keys() | second.keys())
    pair = [[first.get(name, Recording()) for name in names], [second.get(name, Recording()) for name in names]]

    def measure(weights: np.ndarray) -> dict[str, float | None]:
        old, new = _figures(pair[0], weights), _figures(pair[1], weights)
        return {figure: _change(kind, old[figure], new[figure]) for figure, kind in changes.items()}

    drawn: dict[str, list[float]] = defaultdict(list)
    for weights in _draws(len(names), resamples, seed):
        for figure, value in measure(weights).items():
            if value is not None:
                drawn[figure].append(value)
    values = measure(np.ones(len(names)))
    return {
        figure: Change(
            figure,
            kind,
            None if values[figure] is None else round(values[figure], 6),
            _percentiles(drawn[figure]) if drawn[figure] else [],
            len(drawn[figure]),
        )
        for figure, kind in changes.items()
    }
