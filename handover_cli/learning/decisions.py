"""The decision a model carries for `predict` and live: its window and its decision rule (smoothing), chosen on the
training videos only by what a robot pays for. Every rule of that choice is here, so the defaults live in one
place: the candidates, the latency budget and the event cost (which methods choose by default is
`config.decision_defaults`, beside every other default).

The choice (`--window auto`, and the rule with it unless one is given): whole training videos are held out in turn
(INNER_FOLDS folds, stratified by video label); each held-out part's videos are spliced into streams as
`eval --split-by stream` splices test videos, and classified per frame by a model fitted on the other training
videos. Every candidate window × rule is then applied to those probabilities by the functions `predict` applies
(`window_means`, `Smoother`, `OnsetDetector` through `onset_events`), the streams are judged (`learning.streams`),
and the candidate of the lowest `event_cost` wins (the earlier in CANDIDATE order on a tie). Under a false-alarm
budget (`--false-alarms-per-hour`) the fastest candidate whose false alarms stay within it wins instead
(`within_budget`), and every choice records what each of BUDGETS_PER_HOUR would choose, for `eval`'s operating
points.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handover_cli.config import SmoothingConfig, window_seconds
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.splits import n_videos, video_splits
from handover_cli.learning.streams import plan_streams, splice, stream_outcome, summarise_streams, video_kind
from handover_cli.learning.temporal import Smoother, onset_events
from handover_cli.learning.windows import evidence_weight, is_evidence, window_means, windowed
from handover_cli.schemas import (
    BudgetChoice,
    DecisionChoice,
    FrameRecord,
    Split,
    StreamOutcome,
    StreamSummary,
    TrainConfig,
)

INNER_FOLDS = 5
# Mixed into the seed of the inner folds, so `train --seed S` on all videos never holds out the same folds as
# `eval --seed S` does: its decision line would be in-sample on eval's streams.
INNER_SEED_STREAM = 28
# Fewer training videos than this: too few to hold whole videos out; the default decision is per frame.
MIN_VIDEOS = 3
TOO_FEW_VIDEOS = "too few training videos to choose on streams"

# The candidates: windows in seconds (1 = the frame alone), and decision rules. Windows up to 5 s, a threshold of
# 0.9 and holds up to 1.5 s let the choice buy fewer false starts with the onset the latency budget leaves.
WINDOWS: tuple[int | str, ...] = (1, "0.5s", "1s", "1.5s", "2s", "3s", "4s", "5s")
RULES: tuple[SmoothingConfig, ...] = (
    SmoothingConfig(),
    *(
        SmoothingConfig(method="hysteresis", on=on, off=off, min_duration=hold)
        for on, off in ((0.5, 0.5), (0.6, 0.4), (0.7, 0.3), (0.7, 0.5), (0.8, 0.3), (0.8, 0.5), (0.9, 0.3), (0.9, 0.5))
        for hold in (0.0, 0.5, 1.0, 1.5)
    ),
    *(SmoothingConfig(method="ema", ema_tau=tau) for tau in (0.5, 1.0, 2.0)),
)

# The event cost, in units of the targets a robot is held to: a median onset within LATENCY_BUDGET_S, at most
# 1 offer in 12 missed, at most 1 false alarm per minute of video without an offer. A false alarm is a false start
# or an offer end never followed: either way the robot believes in an offer the person is not making (a rule that
# stays on through a negative video instead of starting again there is no better). The onset is the median over
# the offers the decision was off for: one it was already on for (after a false start) has delay 0 by no merit of
# the rule. Each target missed by its own size costs 1: a false alarm per minute, a twelfth of the offers missed,
# or LATE_UNIT_S of median onset over the budget. The median onset itself breaks near-ties.
LATENCY_BUDGET_S = 1.5
LATE_UNIT_S = 0.5
MISS_UNIT = 1 / 12
ONSET_TIE_BREAK = 0.05  # per second of median onset
ALL_MISSED_S = 60.0  # the median onset of a candidate that follows no offer it was off for

# The false-alarm budgets `eval --split-by stream` reports operating points for, per hour of video without an offer.
# On kwan2020 (6.5 distinct minutes without an offer) 30 an hour is about 3 false alarms in all.
BUDGETS_PER_HOUR = (15.0, 30.0, 60.0, 120.0, 240.0)

MethodFit = Callable[[Sequence[FrameRecord], TrainConfig, Path, Reporter], object]


def false_alarms_per_minute(summary: StreamSummary) -> float:
    """False starts and offer ends never followed, per minute of video without an offer."""
    alarms = summary.false_starts + summary.offset.misses
    return alarms / summary.negative_minutes if summary.negative_minutes > 0 else 0.0


def event_cost(summary: StreamSummary) -> float:
    onset = summary.onset.fresh_median_s if summary.onset.fresh_median_s is not None else ALL_MISSED_S
    misses = summary.onset.misses / summary.onset.n if summary.onset.n else 0.0
    late = max(0.0, onset - LATENCY_BUDGET_S) / LATE_UNIT_S
    return false_alarms_per_minute(summary) + misses / MISS_UNIT + late + ONSET_TIE_BREAK * onset


@dataclass
class Candidate:
    """A window and rule judged on the inner streams."""

    window: int | str
    rule: SmoothingConfig
    summary: StreamSummary

    @property
    def per_hour(self) -> float:
        return 60 * false_alarms_per_minute(self.summary)

    def speed(self) -> tuple[float, float]:
        """Lower is faster: the best event recall at the tolerance (a start soon enough inside the offer), then the
        lowest median onset over the offers the decision was off for."""
        onset = self.summary.onset.fresh_median_s
        return (-self.summary.events.recall, ALL_MISSED_S if onset is None else onset)


def within_budget(candidates: Sequence[Candidate], budget: float) -> tuple[Candidate, bool]:
    """The fastest candidate whose false alarms per hour stay within `budget` (fewer false alarms, then the
    earlier, on a tie), and True; when none does, the one of fewest false alarms (the faster on a tie), and False."""
    kept = [c for c in candidates if c.per_hour <= budget]
    if kept:
        return min(kept, key=lambda c: (*c.speed(), c.per_hour)), True
    return min(candidates, key=lambda c: (c.per_hour, *c.speed())), False


def budget_choice(candidates: Sequence[Candidate], budget: float) -> BudgetChoice:
    chosen, kept = within_budget(candidates, budget)
    return BudgetChoice(
        false_alarms_per_hour=budget,
        window=chosen.window,
        smoothing=chosen.rule,
        within_budget=kept,
        inner_false_alarms_per_hour=round(chosen.per_hour, 6),
        inner_recall=chosen.summary.events.recall,
        inner_fresh_onset_median_s=chosen.summary.onset.fresh_median_s,
    )


def over_budget_line(choice: DecisionChoice) -> str | None:
    """The one line `train` adds when no candidate kept within its budget; None else."""
    if choice.within_budget is not False:
        return None
    inner = choice.inner
    fewest = 60 * false_alarms_per_minute(inner)
    return (
        f"decision: no candidate of {choice.candidates} kept within {choice.false_alarms_per_hour:g} false alarms "
        f"per hour on the inner streams; chose the one of fewest ({fewest:.1f} per hour)"
    )


class NoInnerStreams(Exception):
    """Why no inner stream can be made (the decision stays per frame): too few videos, or an inner fold that cannot
    be fitted."""


@dataclass
class InnerStream:
    """A stream of held-out training videos, linked, with each frame's out-of-fold probability."""

    name: str
    split: int
    records: list[FrameRecord]
    sources: list[str]
    probability: dict[int, float]
    # what every candidate reads of the records, read once (hundreds of candidates judge each stream)
    _frames: dict[bool, tuple[list[float], list[int], list[bool]]] = field(default_factory=dict, repr=False)
    _weights: dict[tuple[int | str, bool], list[float]] = field(default_factory=dict, repr=False)

    def frames(self, no_object_rule: bool) -> tuple[list[float], list[int], list[bool]]:
        """Each frame's time, label and whether it is evidence."""
        if no_object_rule not in self._frames:
            records = self.records
            self._frames[no_object_rule] = (
                [record.time_s for record in records],
                [record.label for record in records],
                [is_evidence(record, no_object_rule) for record in records],
            )
        return self._frames[no_object_rule]

    def weights(self, window: int | str, no_object_rule: bool) -> list[float]:
        """Each frame's `evidence_weight` in `window`."""
        key = (window, no_object_rule)
        if key not in self._weights:
            self._weights[key] = [evidence_weight(record, window, no_object_rule) for record in self.records]
        return self._weights[key]


def inner_splits(records: Sequence[FrameRecord], seed: int) -> list[Split]:
    """The inner folds over the training videos, drawn apart from `eval`'s outer folds of the same seed."""
    return video_splits(records, min(INNER_FOLDS, n_videos(records)), [seed, INNER_SEED_STREAM])


def inner_streams(
    records: Sequence[FrameRecord], config: TrainConfig, fit: MethodFit, store_dir: Path
) -> list[InnerStream]:
    """The streams of every inner fold's held-out videos (one or more); raises NoInnerStreams when there are too few
    videos, or a fold's fit fails (its training part holds one class only, say)."""
    if n_videos(records) < MIN_VIDEOS:
        raise NoInnerStreams(TOO_FEW_VIDEOS)
    by_key = {record.key: record for record in records}
    per_frame = config.model_copy(update={"window": 1, "smoothing": None})
    streams: list[InnerStream] = []
    splits = inner_splits(records, config.seed)
    for split in splits:
        try:
            model = fit([by_key[key] for key in split.train], per_frame, store_dir, QUIET)
        except InputError as err:
            raise NoInnerStreams(f"inner fold {split.index} of {len(splits)} could not be fitted: {err}") from err
        videos: dict[str, list[FrameRecord]] = defaultdict(list)
        for key in split.test:
            videos[by_key[key].video_name].append(by_key[key])
        for frames in videos.values():
            frames.sort(key=lambda r: r.frame)
        kinds = {name: video_kind([r.label for r in frames]) for name, frames in videos.items()}
        fold = []
        for index, names in enumerate(plan_streams(kinds, config.seed + split.index)):
            name = f"inner{split.index}-stream{index}"
            stream = splice([videos[video] for video in names], name)
            link_videos(stream)
            fold.append(InnerStream(name, split.index, stream, [v for v in names for _ in videos[v]], {}))
        everything = [record for stream in fold for record in stream.records]
        probabilities = model.predict_proba(everything) if everything else []
        of = {stream.name: stream for stream in fold}
        for record, p in zip(everything, probabilities, strict=True):
            of[record.video_name].probability[id(record)] = float(p)
        streams += fold
    return streams


def judge(stream: InnerStream, values, rule: SmoothingConfig, no_object_rule: bool, window: int | str) -> StreamOutcome:
    """One stream decided as `PredictSession` decides it, from its probabilities `values` in `window`."""
    times, labels, evidence = stream.frames(no_object_rule)
    update = Smoother(rule, ramps=window_seconds(window) is not None).update
    frames = zip(
        np.asarray(values, float).tolist(), times, evidence, stream.weights(window, no_object_rule), strict=True
    )
    decisions = [update(value, time, seen, weight)[1] for value, time, seen, weight in frames]
    events = onset_events(decisions, range(len(decisions)), times, stream.name)
    starts = [event["frame"] for event in events if event["event"] == "handover_start"]
    return stream_outcome(stream.name, stream.split, stream.sources, times, labels, decisions, starts)


def choose_decision(
    records: Sequence[FrameRecord], config: TrainConfig, fit: MethodFit, store_dir: Path
) -> DecisionChoice:
    """The window (when "auto") and rule (when "auto") of the lowest event cost on inner streams, or under
    `config.false_alarms_per_hour` the fastest within it; per frame when no inner stream can be made, saying why."""
    windows = WINDOWS if config.window == "auto" else (config.window,)
    given = config.smoothing if isinstance(config.smoothing, SmoothingConfig) else SmoothingConfig()
    rules = RULES if config.smoothing == "auto" else (given,)
    rules = tuple(rule.model_copy(update={"threshold": config.threshold}) for rule in rules)
    budget = config.false_alarms_per_hour
    try:
        streams = inner_streams(records, config, fit, store_dir)
    except NoInnerStreams as err:
        return DecisionChoice(
            window=windows[0],
            smoothing=rules[0],
            latency_budget_s=LATENCY_BUDGET_S,
            candidates=0,
            cost=None,
            unchosen=str(err),
            false_alarms_per_hour=budget,
        )
    candidates = []
    for window in windows:
        values = [window_means(s.records, window, s.probability, config.no_object_rule) for s in streams]
        for rule in rules:
            outcomes = [judge(s, v, rule, config.no_object_rule, window) for s, v in zip(streams, values, strict=True)]
            # the outcomes dropped: hundreds of candidates are kept, the chosen one's summary recorded without them
            candidates.append(Candidate(window, rule, summarise_streams(outcomes).model_copy(update={"streams": []})))
    if budget is None:
        chosen, kept = min(candidates, key=lambda c: event_cost(c.summary)), None
    else:
        chosen, kept = within_budget(candidates, budget)
    budgets = sorted({*BUDGETS_PER_HOUR, *([budget] if budget is not None else [])})
    return DecisionChoice(
        window=chosen.window,
        smoothing=chosen.rule,
        latency_budget_s=LATENCY_BUDGET_S,
        candidates=len(candidates),
        cost=round(event_cost(chosen.summary), 6),
        inner=chosen.summary,
        false_alarms_per_hour=budget,
        within_budget=kept,
        budgets=[budget_choice(candidates, b) for b in budgets],
    )


def fit_decided(
    records: Sequence[FrameRecord], config: TrainConfig, fit: MethodFit, store_dir: Path, reporter: Reporter
):
    """Fit with `fit`, the window and rule chosen first where they are "auto"; the predictor's `decision` holds
    the choice (None when nothing was chosen)."""
    choice = None
    if config.window == "auto" or config.smoothing == "auto":
        choice = choose_decision(records, config, fit, store_dir)
        config = config.model_copy(update={"window": choice.window, "smoothing": choice.smoothing})
    predictor = windowed(fit(records, config, store_dir, reporter))
    predictor.decision = choice
    return predictor


def with_decision(predictor, window: int | str, rule: SmoothingConfig):
    """A copy of a fitted predictor deciding with `window` and `rule` instead (the classifier shared)."""
    base = copy.copy(getattr(predictor, "base", predictor))
    base.config = base.config.model_copy(update={"window": window, "smoothing": rule})
    return windowed(base)
