"""`handover eval --split-by stream`: each by-video fold's test videos spliced into streams (`learning.streams`)
and classified through `PredictSession`, exactly as `predict` classifies a video and live a camera (the model's
window, its decision rule unless one is given, onset events); the streams' table and `streams.png`; and, where the
decision is chosen, the operating points: the rule each false-alarm budget chose inside each fold's training
videos, judged on its outer streams, their table and `operating_points.png`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rich.table import Table

from handover_cli.config import PredictConfig
from handover_cli.learning.decisions import with_decision
from handover_cli.learning.methods import Predictor
from handover_cli.learning.stream_scores import RESAMPLES, event_scores
from handover_cli.learning.streams import plan_streams, seconds_text, splice, stream_outcome, video_kind
from handover_cli.learning.temporal import describe
from handover_cli.render.plots import operating_points as draw_points
from handover_cli.render.plots import stream_traces
from handover_cli.schemas import (
    BudgetChoice,
    EventScores,
    FrameRecord,
    MethodResult,
    OnsetEvent,
    OperatingPoint,
    PredictionLine,
    StreamOutcome,
)
from handover_cli.session.classify import PredictSession

# streams.png shows this many streams of the first split (each kind of splice, and a recording with a real change).
FIGURE_STREAMS = 4


@dataclass
class Trace:
    """One classified stream, frame by frame, as `predict` wrote it."""

    name: str
    sources: list[str]
    times: list[float]
    labels: list[int]
    probabilities: list[float] = field(default_factory=list)
    decisions: list[int] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)
    ends: list[int] = field(default_factory=list)


def classify_stream(predictor, records: Sequence[FrameRecord], sources: Sequence[str]) -> Trace:
    """`records` (one stream, in order) through a fresh `PredictSession` with the model's own window and rule;
    the lines it emits, as `predict` writes them."""
    lines: list[PredictionLine | OnsetEvent] = []
    config = PredictConfig(model=None, events=True, features=False)
    session = PredictSession(predictor, config, None, None, lines.append)
    session.run(records, None, [None] * len(records), from_video=True)
    trace = Trace(records[0].video_name, list(sources), [r.time_s for r in records], [int(r.label) for r in records])
    for line in lines:
        if isinstance(line, OnsetEvent):
            (trace.starts if line.event == "handover_start" else trace.ends).append(len(trace.decisions) - 1)
        else:
            trace.probabilities.append(line.probability)
            trace.decisions.append(line.decision)
    return trace


def fold_streams(
    predictor, test: Sequence[FrameRecord], split: int, seed: int
) -> tuple[list[StreamOutcome], list[Trace]]:
    """Every stream of one fold's test videos (`plan_streams`), classified and judged."""
    videos: dict[str, list[FrameRecord]] = defaultdict(list)
    for record in test:
        videos[record.video_name].append(record)
    for frames in videos.values():
        frames.sort(key=lambda r: r.frame)
    kinds = {name: video_kind([r.label for r in frames]) for name, frames in videos.items()}
    outcomes, traces = [], []
    for index, names in enumerate(plan_streams(kinds, seed + split)):
        records = splice([videos[name] for name in names], f"split{split}-stream{index}")
        sources = [name for name in names for _ in videos[name]]
        trace = classify_stream(predictor, records, sources)
        outcomes.append(
            stream_outcome(trace.name, split, sources, trace.times, trace.labels, trace.decisions, trace.starts)
        )
        traces.append(trace)
    return outcomes, traces


def budget_streams(
    predictor: Predictor, test: Sequence[FrameRecord], split: int, seed: int, streams: list[StreamOutcome]
) -> list[tuple[BudgetChoice, list[StreamOutcome]]]:
    """Each budget's choice on the fold's training videos, with the fold's streams judged under it (`streams`, the
    model's own decision's; a rule chosen by several budgets judged once)."""
    decision = predictor.decision
    if decision is None:
        return []

    def key(window, rule) -> str:
        return f"{window} {rule.model_dump_json()}"

    judged = {key(predictor.config.window, predictor.config.smoothing): streams}
    out = []
    for choice in decision.budgets:
        mine = key(choice.window, choice.smoothing)
        if mine not in judged:
            judged[mine] = fold_streams(with_decision(predictor, choice.window, choice.smoothing), test, split, seed)[0]
        out.append((choice, judged[mine]))
    return out


def operating_points(
    parts: Sequence[tuple[float, Sequence[BudgetChoice], Sequence[StreamOutcome]]], seed: int
) -> list[OperatingPoint]:
    """(budget, choices, outer streams) of every fold (or seed) pooled per budget: the realised false alarms per
    hour, the miss rate and fresh onset, with intervals by bootstrap over recordings (`stream_scores`)."""
    pooled: dict[float, tuple[list[BudgetChoice], list[StreamOutcome]]] = defaultdict(lambda: ([], []))
    for budget, choices, outcomes in parts:
        pooled[budget][0].extend(choices)
        pooled[budget][1].extend(outcomes)
    points = []
    for budget in sorted(pooled):
        choices, outcomes = pooled[budget]
        events = event_scores(outcomes, resamples=RESAMPLES, seed=seed)
        interval = events.intervals.get("false_alarms_per_minute", [])
        points.append(
            OperatingPoint(
                false_alarms_per_hour=budget,
                choices=choices,
                realised_per_hour=round(60 * events.false_alarms_per_minute, 6),
                realised_interval=[round(60 * value, 6) for value in interval],
                events=events,
                streams=outcomes,
            )
        )
    return points


def resolution_per_hour(results: Sequence[MethodResult]) -> float | None:
    """One false alarm in the distinct minutes labelled 0 the operating points rest on, per hour."""
    first = next((r.operating_points[0].events for r in results if r.operating_points), None)
    return 60 / first.distinct_negative_minutes if first and first.distinct_negative_minutes else None


def operating_table(results: Sequence[MethodResult]) -> Table:
    """Per budget: how many splits kept within it inside, the rules chosen, and on the outer streams the realised
    false alarms per hour, the miss rate and the fresh onset, each with its interval over recordings."""
    resolution = resolution_per_hour(results)
    rests = f"; one false alarm in the distinct minutes labelled 0 is {resolution:.1f} an hour" if resolution else ""
    table = Table(
        title=f"by stream, operating points (a false-alarm budget chosen inside each fold's training videos, judged "
        f"on its outer streams{rests})",
        title_justify="left",
    )
    columns = ["representation", "method", "budget / h", "kept inside", "rules chosen"]
    columns += ["false alarms / h [95 %]", "missed [95 %]", "fresh onset median [95 %]", "event recall [95 %]"]
    for column in columns:
        table.add_column(column)
    for result in results:
        for point in result.operating_points:
            rules = {f"{c.window} {describe(c.smoothing)}" for c in point.choices}
            low, high = point.realised_interval or [point.realised_per_hour] * 2
            table.add_row(
                result.representation,
                result.method,
                f"{point.false_alarms_per_hour:g}",
                f"{sum(c.within_budget for c in point.choices)} of {len(point.choices)}",
                next(iter(rules)) if len(rules) == 1 else f"{len(rules)} rules",
                f"{point.realised_per_hour:.0f} [{low:.0f}, {high:.0f}]",
                _with_interval(point.events, "miss_rate", ".2f"),
                _with_interval(point.events, "fresh_onset_median_s", ".1f"),
                _with_interval(point.events, "recall", ".2f"),
            )
    return table


def draw_operating_points(results: Sequence[MethodResult], path: Path, title: str) -> Path | None:
    """operating_points.png: miss rate against false alarms per hour (log), a point per budget; None without."""
    carrying = [r for r in results if r.operating_points]
    if not carrying:
        return None
    curves = [
        (
            f"{r.representation} / {r.method}",
            [
                (
                    p.false_alarms_per_hour,
                    p.realised_per_hour,
                    p.realised_interval,
                    p.events.miss_rate,
                    p.events.intervals.get("miss_rate", []),
                )
                for p in r.operating_points
            ],
        )  # fmt: skip
        for r in carrying
    ]
    return draw_points(curves, resolution_per_hour(carrying) or 1.0, path, title)


def figure_traces(traces: Sequence[Trace]) -> list[Trace]:
    """A few streams to draw: a negative → positive one, a positive → negative one, and any recording with a
    real change, then the next ones in order."""

    def kind(trace: Trace) -> tuple:
        return tuple(dict.fromkeys(trace.sources))

    picked: list[Trace] = []
    wanted = [
        lambda t: len(kind(t)) == 2 and t.labels[0] == 0,
        lambda t: len(kind(t)) == 2 and t.labels[0] == 1,
        lambda t: len(kind(t)) == 1 and len(set(t.labels)) > 1,
    ]
    for test in wanted:
        found = next((t for t in traces if test(t) and t not in picked), None)
        if found is not None:
            picked.append(found)
    picked += [t for t in traces if t not in picked][: FIGURE_STREAMS - len(picked)]
    return picked[:FIGURE_STREAMS]


def draw_streams(traces: Sequence[Trace], path: Path, title: str) -> Path:
    return stream_traces(
        [(t.name, " → ".join(dict.fromkeys(t.sources)), t.times, t.labels, t.probabilities, t.decisions, t.starts)
         for t in figure_traces(traces)],
        path,
        title,
    )  # fmt: skip


def _with_interval(events: EventScores, name: str, form: str) -> str:
    value, interval = getattr(events, name), events.intervals.get(name)
    text = "-" if value is None else format(value, form)
    return text + (f" [{interval[0]:{form}}, {interval[1]:{form}}]" if interval else "")


def headline_table(results: Sequence[MethodResult], folder: Path) -> Table:
    """The scores staying on, off or toggling cannot game (`learning.stream_scores`), each with its 95 % interval
    over recordings, and what they rest on."""
    first = next((r.streams.events for r in results if r.streams is not None and r.streams.events), None)
    rests = (
        f"{first.offers} offers of {first.offer_recordings} recordings, {first.distinct_negative_minutes:.1f} "
        f"distinct min labelled 0, {first.recordings} recordings"
        if first
        else "no streams"
    )
    tolerance = f"{first.tolerance_s:g} s" if first else "-"
    table = Table(title=f"by stream, headline (hit: a start within {tolerance}): {rests}", title_justify="left")
    columns = ["representation", "method", "score", "event precision", "event recall", "on without offer"]
    columns += ["fresh onset median", "false alarms / min", "missed"]
    for column in columns:
        table.add_column(column)
    for result in results:
        e = result.streams.events
        if e is None:
            continue
        table.add_row(
            result.representation,
            result.method,
            *(_with_interval(e, name, ".2f") for name in ("score", "precision", "recall", "negative_on_fraction")),
            _with_interval(e, "fresh_onset_median_s", ".1f"),
            _with_interval(e, "false_alarms_per_minute", ".2f"),
            _with_interval(e, "miss_rate", ".2f"),
        )
    return table


def stream_table(results: Sequence[MethodResult], folder: Path) -> Table:
    """One row per representation × method (the `stored`-scored result carries the streams)."""
    first = next((r.streams for r in results if r.streams is not None), None)
    size = f"{first.n_streams} streams, {first.negative_minutes:.1f} min labelled 0" if first else "no streams"
    table = Table(title=f"by stream: {size} -> {folder}", title_justify="left")
    # each offer is missed, on before, or followed after the delay shown (and each end likewise)
    columns = ["representation", "method", "onset median (p90)", "missed offers", "on before"]
    columns += ["false starts / min", "off delay median (p90)", "never off", "off before", "starts / stream"]
    columns += ["frame acc."]
    for column in columns:
        table.add_column(column)
    for result in results:
        s = result.streams
        table.add_row(
            result.representation,
            result.method,
            f"{seconds_text(s.onset.fresh_median_s)} ({seconds_text(s.onset.fresh_p90_s)})",
            f"{s.onset.misses} of {s.onset.n}",
            f"{s.onset.already} of {s.onset.n}",
            f"{s.false_starts_per_minute:.2f}",
            f"{seconds_text(s.offset.fresh_median_s)} ({seconds_text(s.offset.fresh_p90_s)})",
            f"{s.offset.misses} of {s.offset.n}",
            f"{s.offset.already} of {s.offset.n}",
            f"{s.start_events_per_stream:.2f}",
            f"{s.frame_accuracy:.3f}",
        )
    return table


def real_changes_line(result: MethodResult) -> str | None:
    """The label changes inside one recording (kwan2020's video 13), in a line; None without any."""
    real = result.streams.real if result.streams is not None else []
    if not real:
        return None
    parts = [
        f"{t.video} {t.kind} at {t.at_s:.1f} s: "
        + ("never followed" if t.delay_s is None else f"followed after {t.delay_s:.1f} s")
        for t in real
    ]
    return f"{result.representation} / {result.method}, changes inside a recording: " + "; ".join(parts)
