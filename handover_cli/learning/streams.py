"""The stream protocol: held-out videos spliced one after another, as a robot's camera sees a person who is not
offering and then offers (a negative video, then a positive one) or stops offering (positive, then negative), and
what a robot acting on `handover_start` meets there, in seconds.

A stream is judged by its label runs (stored labels: a person offers whether or not the detector sees the object):
- an **onset** is a run of 1s after a run of 0s; its delay is the time from the run's first frame to its first
  frame decided 1, or a miss when none is;
- an **offset** is a run of 0s after a run of 1s; its delay is the time to the first frame decided 0 (never off
  when none is);
- each is in exactly one category: **already** (the decision had the new label on the frame before and on the
  run's first frame, so no event marks it: delay 0 by no merit of the rule), **missed** (never followed while the
  label held), or **followed** after a delay;
- a **false start** is a `handover_start` event on a frame labelled 0, counted per minute of label-0 time.
Transitions inside one recording (kwan2020's video 13) are real ones and are listed apart as well.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from handover_cli.learning.stream_scores import event_scores
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE
from handover_cli.schemas import (
    DelayStats,
    FrameRecord,
    RecordingTally,
    StreamOutcome,
    StreamSummary,
    StreamTransition,
)

# At most this many spliced streams per fold (a seeded sample when a fold allows more), so a store of many
# videos stays quick to evaluate.
MAX_STREAMS_PER_FOLD = 200


def video_kind(labels: Sequence[int]) -> str:
    """ "positive" (every frame 1), "negative" (every frame 0) or "mixed"."""
    values = set(labels)
    return "mixed" if len(values) > 1 else ("positive" if values == {1} else "negative")


def plan_streams(kinds: Mapping[str, str], seed: int, max_streams: int = MAX_STREAMS_PER_FOLD) -> list[tuple[str, ...]]:
    """The streams of one fold's test videos, as tuples of video names: every negative → positive and positive →
    negative pair (a seeded sample of `max_streams` when there are more), then each video no pair holds (mixed
    videos, or a class without the other) alone."""
    negatives = sorted(name for name, kind in kinds.items() if kind == "negative")
    positives = sorted(name for name, kind in kinds.items() if kind == "positive")
    pairs = [(n, p) for n in negatives for p in positives] + [(p, n) for p in positives for n in negatives]
    if len(pairs) > max_streams:
        chosen = np.random.default_rng([seed, 3]).choice(len(pairs), size=max_streams, replace=False)
        pairs = [pairs[i] for i in sorted(chosen)]
    paired = {name for pair in pairs for name in pair}
    return pairs + [(name,) for name in sorted(kinds) if name not in paired]


def splice(parts: Sequence[Sequence[FrameRecord]], name: str) -> list[FrameRecord]:
    """Copies of `parts` (each one video's records in frame order, with times) as one video `name`: frames
    renumbered 0, 1, ... in order, times continuing from one part to the next after one frame step (the parts'
    median step). The copies share the originals' detections (features are computed once)."""
    steps = [step for part in parts for step in np.diff([r.time_s for r in part]) if step > 0]
    step = float(np.median(steps)) if steps else 1.0 / DEFAULT_FRAME_RATE
    out: list[FrameRecord] = []
    offset = 0.0
    for part in parts:
        first = part[0].time_s
        for record in part:
            time_s = round(offset + record.time_s - first, 6)
            out.append(
                record.model_copy(update={"video_name": name, "frame": len(out), "name": None, "time_s": time_s})
            )
        offset = out[-1].time_s + step
    return out


def stream_outcome(
    stream: str,
    split: int,
    sources: Sequence[str],
    times: Sequence[float],
    labels: Sequence[int],
    decisions: Sequence[int],
    starts: Sequence[int],
) -> StreamOutcome:
    """One classified stream, judged: `sources` is each frame's source video, `starts` the frame positions of
    the `handover_start` events."""
    times, labels, decisions = np.asarray(times, float), np.asarray(labels, int), np.asarray(decisions, int)
    n = len(times)
    step = float(np.median(np.diff(times))) if n > 1 else 0.0
    change = np.flatnonzero(np.diff(labels)) + 1
    bounds = [0, *change.tolist(), n]
    started = np.zeros(n, bool)
    started[list(starts)] = True
    transitions = []
    for first, end in zip(bounds[1:], bounds[2:], strict=False):
        label = int(labels[first])
        hits = np.flatnonzero(decisions[first:end] == label)
        inside = np.flatnonzero(started[first:end]) if label else []
        transitions.append(
            StreamTransition(
                kind="onset" if label else "offset",
                video=sources[first],
                at_s=round(float(times[first]), 6),
                delay_s=round(float(times[first + hits[0]] - times[first]), 6) if len(hits) else None,
                within_video=sources[first] == sources[first - 1],
                already=bool(decisions[first - 1] == label and decisions[first] == label),
                start_s=round(float(times[first + inside[0]] - times[first]), 6) if len(inside) else None,
            )
        )
    # each frame lasts until the next one (the last one a step); a stream's opening offer is not judged
    lasts = np.diff(np.append(times, times[-1] + step)) if n else np.zeros(0)
    judged = started & (np.arange(n) >= (bounds[1] if n and labels[0] == 1 else 0))
    return StreamOutcome(
        stream=stream,
        split=split,
        videos=list(dict.fromkeys(sources)),
        n_frames=n,
        duration_s=round(float(lasts.sum()), 6),
        negative_s=round(float(lasts[labels == 0].sum()), 6),
        start_events=len(starts),
        false_starts=int(sum(labels[i] == 0 for i in starts)),
        frame_accuracy=float((decisions == labels).mean()) if n else 0.0,
        transitions=transitions,
        tallies=_tallies(np.asarray(sources), lasts, labels, decisions, judged),
    )


def _tallies(sources: np.ndarray, lasts: np.ndarray, labels, decisions, judged) -> list[RecordingTally]:
    out = []
    for video in dict.fromkeys(sources.tolist()):
        mine, negative = sources == video, labels == 0
        out.append(
            RecordingTally(
                video=video,
                negative_s=round(float(lasts[mine & negative].sum()), 6),
                negative_on_s=round(float(lasts[mine & negative & (decisions == 1)].sum()), 6),
                starts=int((judged & mine).sum()),
                false_starts=int((judged & mine & negative).sum()),
            )
        )
    return out


def _median_p90(delays: Sequence[float]) -> tuple[float | None, float | None]:
    if not len(delays):
        return None, None
    return round(float(np.median(delays)), 6), round(float(np.percentile(delays, 90)), 6)


def delay_stats(transitions: Sequence[StreamTransition]) -> DelayStats:
    """Each transition counted once: missed, already, or followed (the fresh delays)."""
    found = [t.delay_s for t in transitions if t.delay_s is not None]
    fresh = [t.delay_s for t in transitions if t.delay_s is not None and not t.already]
    median_s, p90_s = _median_p90(found)
    fresh_median_s, fresh_p90_s = _median_p90(fresh)
    return DelayStats(
        n=len(transitions),
        misses=len(transitions) - len(found),
        already=sum(t.already for t in transitions),
        median_s=median_s,
        p90_s=p90_s,
        fresh_median_s=fresh_median_s,
        fresh_p90_s=fresh_p90_s,
    )


def summarise_streams(outcomes: Sequence[StreamOutcome], resamples: int = 0, seed: int = 0) -> StreamSummary:
    """Every stream's events pooled: onset and offset delays, false starts per minute of label-0 time, start
    events per stream, frame accuracy over every stream frame; the transitions inside one recording apart; the
    headline scores (`stream_scores`), with `resamples` bootstrap intervals over recordings."""
    transitions = [t for outcome in outcomes for t in outcome.transitions]
    minutes = sum(outcome.negative_s for outcome in outcomes) / 60.0
    false_starts = sum(outcome.false_starts for outcome in outcomes)
    frames = sum(outcome.n_frames for outcome in outcomes)
    return StreamSummary(
        n_streams=len(outcomes),
        n_frames=frames,
        onset=delay_stats([t for t in transitions if t.kind == "onset"]),
        offset=delay_stats([t for t in transitions if t.kind == "offset"]),
        negative_minutes=round(minutes, 6),
        false_starts=false_starts,
        false_starts_per_minute=false_starts / minutes if minutes > 0 else 0.0,
        start_events_per_stream=sum(o.start_events for o in outcomes) / len(outcomes) if outcomes else 0.0,
        frame_accuracy=sum(o.frame_accuracy * o.n_frames for o in outcomes) / frames if frames else 0.0,
        real=[t for t in transitions if t.within_video],
        events=event_scores(outcomes, resamples=resamples, seed=seed),
        streams=list(outcomes),
    )


def seconds_text(value: float | None) -> str:
    """A delay as the stream table and `train`'s decision line print it: "-" where there is none."""
    return "-" if value is None else f"{value:.1f} s"
