"""The stream protocol (`eval --split-by stream`): which videos are spliced, how a stream is judged in seconds, and
that its streams are classified exactly as `handover predict` classifies the same frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import BOX, frame
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.learning.decisions import BUDGETS_PER_HOUR
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.option_values import make_config
from handover_cli.learning.stream_scores import FIGURES, Change, event_scores, paired_changes
from handover_cli.learning.streams import plan_streams, splice, stream_outcome, summarise_streams, video_kind
from handover_cli.schemas import FeatureStore, FrameRecord, MethodResult, StreamSummary
from handover_cli.stages.evaluate_streams import fold_streams
from handover_cli.stages.train import train


def clip(video: str, labels: list[int], step: float = 0.5) -> list[FrameRecord]:
    made = frame(objects=(BOX,))
    return [
        made.model_copy(update={"video_name": video, "frame": 10 * i, "time_s": 3.0 + step * i, "label": label})
        for i, label in enumerate(labels)
    ]


def test_a_stream_is_judged_by_its_label_runs_in_seconds():
    times = [0.5 * i for i in range(8)]
    labels = [0, 0, 0, 1, 1, 1, 0, 0]
    decisions = [0, 1, 0, 0, 1, 1, 1, 0]
    sources = ["n"] * 3 + ["p"] * 3 + ["m"] * 2
    outcome = stream_outcome("s", 0, sources, times, labels, decisions, starts=[1, 4])
    onset, offset = outcome.transitions
    assert (onset.kind, onset.video, onset.at_s, onset.delay_s, onset.already) == ("onset", "p", 1.5, 0.5, False)
    assert (offset.kind, offset.at_s, offset.delay_s, offset.already) == ("offset", 3.0, 0.5, False)
    # the start at frame 1 is on a frame labelled 0; the one at frame 4 is the offer's
    assert (outcome.start_events, outcome.false_starts) == (2, 1)
    # label 0 from 0 s to the offer (1.5 s) and from 3.0 s to one step past the last frame (4.0 s)
    assert outcome.negative_s == pytest.approx(2.5)
    assert outcome.duration_s == pytest.approx(4.0)
    assert outcome.frame_accuracy == pytest.approx(5 / 8)


def test_an_offer_never_decided_is_a_miss_and_a_change_inside_one_recording_is_real():
    outcome = stream_outcome(
        "s", 0, ["a"] * 4 + ["b"] * 2, [0, 1, 2, 3, 4, 5], [1, 1, 0, 0, 1, 1], [1] * 4 + [0] * 2, [0]
    )
    offset, onset = outcome.transitions
    assert (offset.delay_s, offset.within_video) == (None, True)  # never off while labelled 0
    assert (onset.delay_s, onset.within_video) == (None, False)  # the offer of b is missed
    summary = summarise_streams([outcome])
    assert (summary.onset.n, summary.onset.misses, summary.onset.median_s) == (1, 1, None)
    assert (summary.offset.misses, summary.false_starts, summary.start_events_per_stream) == (1, 0, 1.0)
    assert [t.video for t in summary.real] == ["a"]


def test_one_frame_per_video_puts_each_offer_and_end_in_one_category():
    # on before the offer, off on its only frame: a miss, not also "on before"; likewise an end
    onset = stream_outcome("s", 0, ["n", "p"], [0.0, 0.5], [0, 1], [1, 0], [0]).transitions[0]
    offset = stream_outcome("s", 0, ["p", "n"], [0.0, 0.5], [1, 0], [0, 1], [1]).transitions[0]
    assert (onset.delay_s, onset.already) == (None, False)
    assert (offset.delay_s, offset.already) == (None, False)
    # off before the end and off on it: "off before", and not a delay of 0 in the off-delay median
    summary = summarise_streams(
        [stream_outcome("s", 0, ["p"] * 2 + ["n"] * 2, [0, 1, 2, 3], [1, 1, 0, 0], [1, 0, 0, 0], [0])]
    )
    assert (summary.offset.n, summary.offset.misses, summary.offset.already) == (1, 0, 1)
    assert (summary.offset.fresh_median_s, summary.offset.fresh_p90_s) == (None, None)


@given(st.lists(st.tuples(st.integers(0, 1), st.integers(0, 1)), min_size=1, max_size=30))
def test_misses_already_and_followed_add_up_to_every_transition(frames):
    labels, decisions = [label for label, _ in frames], [decision for _, decision in frames]
    outcome = stream_outcome("s", 0, ["v"] * len(frames), [0.5 * i for i in range(len(frames))], labels, decisions, [])
    summary = summarise_streams([outcome])
    for kind, stats in (("onset", summary.onset), ("offset", summary.offset)):
        mine = [t for t in outcome.transitions if t.kind == kind]
        followed = [t for t in mine if t.delay_s is not None and not t.already]
        assert stats.misses + stats.already + len(followed) == stats.n == len(mine)
        assert all(t.delay_s == 0 for t in mine if t.already)


def test_every_negative_positive_pair_both_ways_then_the_rest_alone():
    kinds = {"n1": "negative", "n2": "negative", "p1": "positive", "m": "mixed"}
    assert plan_streams(kinds, seed=0) == [("n1", "p1"), ("n2", "p1"), ("p1", "n1"), ("p1", "n2"), ("m",)]
    assert plan_streams({"p1": "positive", "p2": "positive"}, seed=0) == [("p1",), ("p2",)]
    many = {f"n{i}": "negative" for i in range(5)} | {f"p{i}": "positive" for i in range(5)}
    sampled = plan_streams(many, 0, max_streams=7)
    pairs = [stream for stream in sampled if len(stream) == 2]
    # a seeded sample of 7 of the 50 pairs, then each video no sampled pair holds, alone
    assert len(set(pairs)) == 7 and sampled == plan_streams(many, 0, max_streams=7)
    assert {name for (name,) in sampled[7:]} == set(many) - {name for pair in pairs for name in pair}
    assert video_kind([1, 1]) == "positive" and video_kind([0]) == "negative" and video_kind([0, 1]) == "mixed"


def test_a_splice_renumbers_the_frames_and_continues_the_time():
    negative, positive = clip("n", [0, 0, 0]), clip("p", [1, 1])
    stream = splice([negative, positive], "s")
    assert [(r.key, r.time_s, r.label) for r in stream] == [
        ("s/0", 0.0, 0), ("s/1", 0.5, 0), ("s/2", 1.0, 0), ("s/3", 1.5, 1), ("s/4", 2.0, 1),
    ]  # fmt: skip
    # the copies share the detections, and the originals are left as they were
    assert stream[3].object_detection is positive[0].object_detection
    assert (positive[0].key, positive[0].time_s) == ("p/0", 3.0)


def pure_store(tmp_path, n_videos: int = 8):
    """A synthetic store whose videos are each all handover or all not (as kwan2020's)."""
    store = synthetic_store(n_videos, 24, seed=5, p_bad=0.0)
    frames = [
        record.model_copy(update={"label": int(record.video_name[-1]) % 2}) for record in store.frames if record.ok
    ]
    return write_store(FeatureStore(meta=store.meta, frames=frames), tmp_path / "feats.json")


def test_stream_streams_are_classified_as_predict_classifies_them(tmp_path, cli):
    path = pure_store(tmp_path)
    train(path, tmp_path / "run", make_config(window=3), QUIET)
    predictor = load_predictor(tmp_path / "run")
    records = [r for r in FeatureStore.model_validate_json(path.read_text()).frames if r.video_name < "video04"]
    outcomes, traces = fold_streams(predictor, records, 0, 0)
    assert [o.videos for o in outcomes] == [
        ["video00", "video01"], ["video00", "video03"], ["video02", "video01"], ["video02", "video03"],
        ["video01", "video00"], ["video01", "video02"], ["video03", "video00"], ["video03", "video02"],
    ]  # fmt: skip
    by_video = {name: [r for r in records if r.video_name == name] for name in ("video02", "video03")}
    stream = splice([by_video["video02"], by_video["video03"]], "split0-stream3")
    spliced = write_store(FeatureStore(frames=stream), tmp_path / "stream.json")
    result = cli("predict", spliced, "-m", tmp_path / "run", "--events", "--no-features")
    assert result.exit_code == 0, result.stderr
    lines = [json.loads(text) for text in result.stdout.splitlines()]
    trace = traces[3]
    assert [line["decision"] for line in lines if "event" not in line] == trace.decisions
    np.testing.assert_allclose([line["probability"] for line in lines if "event" not in line], trace.probabilities)
    starts = [line["frame"] for line in lines if line.get("event") == "handover_start"]
    assert starts == [stream[i].frame for i in trace.starts]


def test_eval_by_stream_writes_the_streams_and_their_figure(tmp_path, cli):
    path = pure_store(tmp_path)
    result = cli("eval", path, "-o", tmp_path / "eval", "--split-by", "stream", "--splits", "2", "--window", "3")
    assert result.exit_code == 0, result.stderr
    assert "by stream: 16 streams" in result.stderr
    assert "geometry / hgb, decisions by split: 0: window 3, " in result.stderr
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["split_by"] == "stream"
    rule, stored = metrics["results"]
    assert rule["streams"] is None and len(rule["per_video"]) == 8
    streams = stored["streams"]
    # 2 folds of 2 positive and 2 negative videos: 8 pairs each; one onset per negative -> positive stream, one
    # offset per positive -> negative one
    assert (streams["n_streams"], streams["onset"]["n"], streams["offset"]["n"]) == (16, 8, 8)
    assert streams["n_frames"] == 16 * 48
    assert (tmp_path / "eval" / "streams.png").stat().st_size > 10_000
    splits = json.loads((tmp_path / "eval" / "splits.json").read_text())
    assert splits["split_by"] == "stream"


def judged(name: str, parts: list[tuple[str, int, int]], decisions: list[int]):
    """A stream of `parts` (video, label, frames) at 2 fps, decided as `decisions` (starts at each 0 -> 1)."""
    sources = [video for video, _, count in parts for _ in range(count)]
    labels = [label for _, label, count in parts for _ in range(count)]
    starts = [i for i, d in enumerate(decisions) if d and not (i and decisions[i - 1])]
    return stream_outcome(name, 0, sources, [0.5 * i for i in range(len(labels))], labels, decisions, starts)


def rule_outcomes(rule) -> list:
    """Two negative and two positive recordings, every pair both ways, decided by `rule(labels)`."""
    outcomes = []
    for first, second in [("n1", "p1"), ("n1", "p2"), ("n2", "p1"), ("n2", "p2"), ("p1", "n1"), ("p2", "n2")]:
        parts = [(video, int(video[0] == "p"), 12) for video in (first, second)]
        labels = [label for _, label, count in parts for _ in range(count)]
        outcomes.append(judged(f"{first}-{second}", parts, rule(labels)))
    return outcomes


def useful(labels: list[int]) -> list[int]:
    # follows each change two frames (1 s) late, with one false start of one frame in n1
    decided = [0, 0, *labels[:-2]]
    decided[4] = 1 if labels[4] == 0 else decided[4]
    return decided


TRIVIAL = {
    "always on": lambda labels: [1] * len(labels),
    "never on": lambda labels: [0] * len(labels),
    "toggling": lambda labels: [i % 2 for i in range(len(labels))],
}


def test_always_on_never_on_and_toggling_score_below_a_useful_rule():
    good = event_scores(rule_outcomes(useful))
    assert (good.offers, good.hits, good.recall) == (4, 4, 1.0)
    assert 0.5 < good.score < 1.0 and good.fresh_onset_median_s == 1.0
    scores = {name: event_scores(rule_outcomes(rule)) for name, rule in TRIVIAL.items()}
    assert all(trivial.score < good.score for trivial in scores.values())
    # always on starts before each offer and stays on: no hit, and every second without an offer on
    assert (scores["always on"].recall, scores["always on"].negative_on_fraction, scores["always on"].score) == (
        0.0, 1.0, 0.0,
    )  # fmt: skip
    assert (scores["never on"].starts, scores["never on"].score) == (0, 0.0)
    assert scores["toggling"].recall == 1.0 and scores["toggling"].precision < 0.2


def test_intervals_are_drawn_over_recordings_so_replicated_streams_add_nothing():
    outcomes = rule_outcomes(useful)
    once = event_scores(outcomes, resamples=200, seed=1)
    four = event_scores(outcomes * 4, resamples=200, seed=1)
    assert once.intervals == four.intervals and set(once.intervals) == set(FIGURES)
    low, high = once.intervals["score"]
    assert low <= once.score <= high
    # 4 recordings, the offers in 2 of them; 12 frames of 0.5 s labelled 0 in each negative recording, once
    assert (four.recordings, four.offer_recordings, four.offers) == (4, 2, 16)
    assert four.distinct_negative_minutes == pytest.approx(2 * 6.0 / 60)


# two whole evals by stream (8 s): behind `slow`, as eval's other end-to-end runs are
@pytest.mark.slow
def test_eval_seeds_pools_each_seeds_streams_with_intervals_over_recordings(tmp_path, cli):
    path = pure_store(tmp_path)
    args = ("eval", path, "-o", tmp_path / "eval", "--split-by", "stream", "--splits", "2", "--window", "3")
    result = cli(*args, "--seeds", "0-1")
    assert result.exit_code == 0, result.stderr
    pooled = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    each = [json.loads((tmp_path / "eval" / f"seed-{s}" / "metrics.json").read_text()) for s in (0, 1)]
    streams = pooled["results"][1]["streams"]
    assert streams["seeds"] == [0, 1] and pooled["n_splits"] == 4
    assert streams["n_streams"] == sum(run["results"][1]["streams"]["n_streams"] for run in each) == 32
    # 8 recordings in both seeds: the distinct minutes are those of one seed
    events = streams["events"]
    assert events["recordings"] == 8 and events["resamples"] == 1000
    one = each[0]["results"][1]["streams"]["events"]
    assert events["distinct_negative_minutes"] == pytest.approx(one["distinct_negative_minutes"])
    assert events["offers"] == 2 * one["offers"]
    assert "geometry / hgb, by video (rule, pooled per seed): accuracy " in result.stderr


@pytest.mark.parametrize(
    ("extra", "line"),
    [
        (("--seeds", "0-x"), "--seeds '0-x': give a range A-B or a list A,B,... of seeds (e.g. 0-4)"),
        (("--seeds", "4-0"), "--seeds 4-0: give between 1 and 100 seeds, the first no greater than the last"),
        (("--seeds", "0-1", "--seed", "3"), "--seeds draws each seed's folds: drop --seed and --splits-file"),
        (("--seeds", "0-1", "--split-by", "frame"), "--seeds pools by-video folds: use it with --split-by video or "
         "stream, not frame"),
    ],
)  # fmt: skip
def test_eval_seeds_refuses_what_it_cannot_pool(tmp_path, cli, extra, line):
    path = pure_store(tmp_path)
    result = cli("eval", path, "-o", tmp_path / "eval", *extra)
    assert result.exit_code != 0
    assert result.stderr.strip().splitlines()[-1] == f"error: {line}"


def test_a_stream_summary_written_before_the_headline_still_loads():
    old = {
        "n_streams": 1, "n_frames": 2, "negative_minutes": 0.1, "false_starts": 0, "false_starts_per_minute": 0.0,
        "start_events_per_stream": 1.0, "frame_accuracy": 0.5,
        "onset": {"n": 1, "misses": 0, "already": 1, "median_s": 0.0, "p90_s": 0.0, "fresh_median_s": None},
        "offset": {"n": 0, "misses": 0, "median_s": None, "p90_s": None},
        "streams": [{
            "stream": "s", "split": 0, "videos": ["n", "p"], "n_frames": 2, "duration_s": 1.0, "negative_s": 0.5,
            "start_events": 1, "false_starts": 1, "frame_accuracy": 0.5,
            "transitions": [{"kind": "onset", "video": "p", "at_s": 0.5, "delay_s": 0.0, "within_video": False,
                             "already": True}],
        }],
    }  # fmt: skip
    summary = StreamSummary.model_validate(old)
    assert summary.events is None and summary.seeds == [] and summary.streams[0].tallies == []
    assert summary.streams[0].transitions[0].start_s is None


# an eval by stream choosing a rule per budget in every fold (8 s): behind `slow`
@pytest.mark.slow
def test_eval_by_stream_reports_each_budgets_operating_point_chosen_inside_each_fold(tmp_path, cli):
    path = pure_store(tmp_path)
    args = ("eval", path, "-o", tmp_path / "eval", "--split-by", "stream", "--splits", "2", "--method", "logreg")
    result = cli(*args, "--seeds", "0-1", "--false-alarms-per-hour", "45")
    assert result.exit_code == 0, result.stderr
    assert "by stream, operating points (a false-alarm budget chosen inside each fold's" in result.stderr
    pooled = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    each = [json.loads((tmp_path / "eval" / f"seed-{s}" / "metrics.json").read_text()) for s in (0, 1)]
    budgets = sorted([*BUDGETS_PER_HOUR, 45.0])
    for run, splits in ((each[0], 2), (each[1], 2), (pooled, 4)):
        rule, stored = (MethodResult.model_validate(result) for result in run["results"])
        assert rule.operating_points == []  # streams are judged on the stored labels
        assert [point.false_alarms_per_hour for point in stored.operating_points] == budgets
        for point in stored.operating_points:
            assert len(point.choices) == splits
            assert {choice.false_alarms_per_hour for choice in point.choices} == {point.false_alarms_per_hour}
            assert point.realised_per_hour == pytest.approx(60 * point.events.false_alarms_per_minute, abs=1e-5)
            low, high = point.realised_interval
            assert low <= point.realised_per_hour <= high
            assert point.events.resamples == 1000 and "miss_rate" in point.events.intervals
            # every point judges the same streams as the model's own decision, under its own rule
            assert len(point.streams) == stored.streams.n_streams
        assert (tmp_path / "eval" / ("" if splits == 4 else f"seed-{run['seed']}") / "operating_points.png").exists()
    # each fold's model was chosen within 45 an hour, as each point of that budget chose inside the fold
    at = budgets.index(45.0)
    chosen = [choice for run in each for choice in run["results"][1]["operating_points"][at]["choices"]]
    fitted = [split for run in each for split in run["results"][1]["splits"]]
    assert [(c["window"], c["smoothing"]) for c in chosen] == [(s["window"], s["smoothing"]) for s in fitted]


def test_operating_points_of_old_metrics_are_none_and_they_still_load():
    old = {
        "representation": "geometry", "method": "hgb", "scoring": "stored", "splits": [],
        "mean": {"accuracy": 0.5, "precision": 0.5, "recall": 0.5, "f1": 0.5, "roc_auc": None},
        "std": {"accuracy": 0.0, "precision": 0.0, "recall": 0.0, "f1": 0.0, "roc_auc": None},
    }  # fmt: skip
    assert MethodResult.model_validate(old).operating_points == []


def scaled(outcomes: list, false_starts: int = 1, later_s: float = 0.0) -> list:
    """`outcomes` with every recording's false starts times `false_starts` and each fresh onset `later_s` later."""

    def onset(t):
        fresh = t.kind == "onset" and t.delay_s is not None and not t.already
        return t.model_copy(update={"delay_s": t.delay_s + later_s}) if fresh else t

    return [
        o.model_copy(
            update={
                "tallies": [t.model_copy(update={"false_starts": t.false_starts * false_starts}) for t in o.tallies],
                "transitions": [onset(t) for t in o.transitions],
            }
        )
        for o in outcomes
    ]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(st.integers(0, 1), min_size=24, max_size=24), min_size=6, max_size=6))
def test_a_model_compared_with_itself_changes_by_nothing_in_every_draw(decisions):
    pairs = [("n1", "p1"), ("n1", "p2"), ("n2", "p1"), ("n2", "p2"), ("p1", "n1"), ("p2", "n2")]
    outcomes = [
        judged(f"{a}-{b}", [(video, int(video[0] == "p"), 12) for video in (a, b)], decided)
        for (a, b), decided in zip(pairs, decisions, strict=True)
    ]
    changes = paired_changes(outcomes, outcomes, resamples=20, seed=3)
    ratio, difference = changes["false_alarms_per_minute"], changes["fresh_onset_median_s"]
    assert (ratio.kind, difference.kind) == ("ratio", "difference")
    assert ratio.value in (1.0, None) and difference.value in (0.0, None)
    assert ratio.interval == ([1.0, 1.0] if ratio.resamples else [])
    assert difference.interval == ([0.0, 0.0] if difference.resamples else [])


def test_a_known_change_is_recovered_in_every_draw_of_recordings():
    outcomes = rule_outcomes(useful)
    changes = paired_changes(scaled(outcomes, false_starts=3), scaled(outcomes, later_s=0.5), resamples=200, seed=1)
    ratio, difference = changes["false_alarms_per_minute"], changes["fresh_onset_median_s"]
    assert ratio.value == pytest.approx(1 / 3) and ratio.interval == pytest.approx([1 / 3, 1 / 3])
    assert difference.value == pytest.approx(0.5) and difference.interval == pytest.approx([0.5, 0.5])
    # the false start is n1's alone, so a draw without n1 has no ratio; one without p1 or p2, no onset
    assert 0 < ratio.resamples < difference.resamples < 200
    assert paired_changes(outcomes, outcomes)["false_alarms_per_minute"] == Change(
        "false_alarms_per_minute", "ratio", 1.0, [], 0
    )
