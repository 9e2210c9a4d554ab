"""The decision a model carries (`--window auto` and its rule): judged on inner streams exactly as `predict` decides,
chosen by the event cost, reported by `train`, applied by `predict` unless told otherwise; old checkpoints and
stores without times keep working."""

from __future__ import annotations

import itertools
import json
import math
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
from helpers import Cli
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.figure import Figure

from handover_cli.console import QUIET
from handover_cli.dev.synthetic import legacy_items, synthetic_store, write_store
from handover_cli.errors import ConfigError
from handover_cli.learning import decisions
from handover_cli.learning.decisions import InnerStream, event_cost, judge
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.option_values import make_config
from handover_cli.learning.splits import make_splits
from handover_cli.learning.streams import splice, stream_outcome, summarise_streams
from handover_cli.learning.temporal import Smoother, SmoothingConfig, onset_events
from handover_cli.learning.windows import window_means
from handover_cli.schemas import DecisionChoice, DelayStats, FeatureStore, StreamSummary, TrainConfig
from handover_cli.stages.evaluate_streams import classify_stream
from handover_cli.stages.train import decision_line, train


def pure_store(tmp_path, n_videos: int = 8):
    """A synthetic store whose videos are each all handover or all not (as kwan2020's)."""
    store = synthetic_store(n_videos, 24, seed=5, p_bad=0.0)
    frames = [
        record.model_copy(update={"label": int(record.video_name[-1]) % 2}) for record in store.frames if record.ok
    ]
    return write_store(FeatureStore(meta=store.meta, frames=frames), tmp_path / "feats.json")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = tmp_path_factory.mktemp("decided")
    store = pure_store(folder)
    result = {"store": store, "run": folder / "run"}
    result["metrics"] = train(store, result["run"], make_config(), QUIET)
    return result


def test_a_candidate_is_judged_as_predict_decides(tmp_path):
    path = pure_store(tmp_path)
    rule = SmoothingConfig(method="hysteresis", on=0.55, off=0.45, min_duration=0.4)
    train(path, tmp_path / "run", make_config(window="0.5s", smoothing=rule), QUIET)
    predictor = load_predictor(tmp_path / "run")
    frames = FeatureStore.model_validate_json(path.read_text()).frames
    parts = [[r for r in frames if r.video_name == name] for name in ("video02", "video01", "video04")]
    stream = splice(parts, "s")
    sources = [r.video_name for part in parts for r in part]
    session = classify_stream(predictor, [r.model_copy() for r in stream], sources)
    # the choice's path: per-frame probabilities, then the functions predict applies
    link_videos(stream)
    base = predictor.base.predict_proba(stream)
    inner = InnerStream("s", 0, stream, sources, dict(zip(map(id, stream), map(float, base), strict=True)))
    values = window_means(stream, "0.5s", inner.probability, True)
    np.testing.assert_allclose(values, session.probabilities, rtol=1e-6)
    judged = judge(inner, values, rule.model_copy(update={"threshold": 0.5}), True, "0.5s")
    assert judged.start_events == len(session.starts) and judged.start_events > 0
    assert judged.frame_accuracy == pytest.approx(np.mean(np.asarray(session.decisions) == session.labels))


def summary(
    fs_per_minute: float, onset: float | None, misses: int = 0, never: int = 0, fresh: float | None = -1.0
) -> StreamSummary:
    """`fresh`: the median onset of the offers the decision was off for (-1: the same as `onset`)."""
    fresh = onset if fresh == -1.0 else fresh
    return StreamSummary(
        n_streams=24,
        n_frames=0,
        onset=DelayStats(n=12, misses=misses, median_s=onset, p90_s=onset, fresh_median_s=fresh),
        offset=DelayStats(n=12, misses=never, median_s=1.0, p90_s=1.0, fresh_median_s=1.0),
        negative_minutes=10.0,
        false_starts=int(fs_per_minute * 10),
        false_starts_per_minute=fs_per_minute,
        start_events_per_stream=1.0,
        frame_accuracy=0.9,
    )


def test_false_alarms_are_false_starts_and_offer_ends_never_followed_per_minute_without_an_offer():
    assert decisions.false_alarms_per_minute(summary(0.3, 1.0, never=2)) == pytest.approx(0.5)
    assert decisions.false_alarms_per_minute(summary(0.0, 1.0).model_copy(update={"negative_minutes": 0.0})) == 0.0


def test_the_event_cost_counts_each_target_missed_by_its_own_size():
    tie = decisions.ONSET_TIE_BREAK
    assert event_cost(summary(0.0, 0.0)) == 0.0
    assert event_cost(summary(1.0, 1.0)) == pytest.approx(1.0 + tie)  # within the latency budget
    assert event_cost(summary(0.0, 2.0)) == pytest.approx(1.0 + 2 * tie)  # 0.5 s over the budget
    assert event_cost(summary(0.0, 1.0, misses=1)) == pytest.approx(1.0 + tie)  # 1 offer in 12 missed
    # an offer end never followed is a false alarm, as a false start is: 1 in 10 minutes, 0.1 per minute
    assert event_cost(summary(0.0, 1.0, never=1)) == pytest.approx(0.1 + tie)
    assert event_cost(summary(0.5, 1.0, never=5)) == pytest.approx(1.0 + tie)
    assert event_cost(summary(0.0, None, misses=12)) > 100
    # the onset paid for is that of the offers the decision was off for: one already on after a false start is 0 s
    assert event_cost(summary(0.0, 0.0, fresh=2.0)) == pytest.approx(1.0 + 2 * tie)
    assert event_cost(summary(0.0, 0.0, fresh=None)) == event_cost(summary(0.0, None))


def test_the_decision_line_says_what_the_choice_cost_on_the_training_streams():
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5)
    inner = summary(1.5, 1.0, misses=1, never=2, fresh=1.3)
    choice = DecisionChoice(window="1s", smoothing=rule, latency_budget_s=1.5, candidates=288, cost=2.0, inner=inner)
    assert decision_line(choice) == (
        "decision: window 1s, hysteresis 0.8/0.3 for 0.5 s; chosen of 288 on 24 streams of training videos (latency "
        "budget 1.5 s): median onset 1.0 s (1.3 s for offers it was off for), 1 of 12 offers missed, 1.50 false "
        "starts per minute, off delay 1.0 s for ends it was on for, 2 of 12 offer ends never followed"
    )
    assert decision_line(choice.model_copy(update={"inner": None})) == (
        "decision: window 1s, hysteresis 0.8/0.3 for 0.5 s (too few training videos to choose on streams)"
    )


def test_train_chooses_and_reports_the_decision_the_model_carries(trained, cli, tmp_path):
    choice = trained["metrics"].decision
    assert (
        choice.window in decisions.WINDOWS and choice.smoothing.model_copy(update={"threshold": 0.5}) in decisions.RULES
    )
    assert choice.candidates == len(decisions.WINDOWS) * len(decisions.RULES)
    assert choice.latency_budget_s == decisions.LATENCY_BUDGET_S and choice.inner.n_streams > 0
    written = json.loads((trained["run"] / "metrics.json").read_text())
    assert written["decision"]["window"] == choice.window
    checkpoint = torch.load(trained["run"] / "model.pt", weights_only=True)
    assert checkpoint["config"]["window"] == choice.window
    assert checkpoint["config"]["smoothing"] == choice.smoothing.model_dump()
    result = cli("train", trained["store"], "-o", tmp_path / "again")
    assert result.exit_code == 0, result.stderr
    line = next(text for text in result.stderr.splitlines() if text.startswith("decision: "))
    assert f"on {choice.inner.n_streams} streams of training videos (latency budget 1.5 s)" in line


def test_predict_applies_the_models_rule_unless_told_otherwise(cli, tmp_path):
    store = pure_store(tmp_path)
    rule = SmoothingConfig(method="hysteresis", on=0.7, off=0.3, min_duration=1.0)
    train(store, tmp_path / "run", make_config(window=1, smoothing=rule), QUIET)
    own = cli("predict", store, "-m", tmp_path / "run", "--no-features")
    per_frame = cli("predict", store, "-m", tmp_path / "run", "--no-features", "--smooth", "none")
    assert own.exit_code == per_frame.exit_code == 0
    own_lines, frame_lines = ([json.loads(t) for t in r.stdout.splitlines()] for r in (own, per_frame))
    # a store gets event lines only when a rule is given, as before
    assert not any("event" in line for line in own_lines + frame_lines)
    assert [line["decision"] for line in frame_lines] == [int(line["probability"] >= 0.5) for line in frame_lines]
    expected, smoothers = [], {}
    for line in frame_lines:
        smoother = smoothers.setdefault(line["video_name"], Smoother(rule))
        expected.append(smoother.update(line["probability"], line["time_s"], line["has_object"])[1])
    assert [line["decision"] for line in own_lines] == expected != [line["decision"] for line in frame_lines]


def test_an_old_checkpoint_without_a_rule_decides_per_frame(trained, tmp_path, cli):
    checkpoint = torch.load(trained["run"] / "model.pt", weights_only=True)
    del checkpoint["config"]["smoothing"]
    checkpoint["config"]["window"] = 5  # a window in frames, as old checkpoints hold
    (tmp_path / "old").mkdir()
    torch.save(checkpoint, tmp_path / "old" / "model.pt")
    old = load_predictor(tmp_path / "old")
    assert (old.config.window, old.config.smoothing) == (5, None)
    result = cli("predict", trained["store"], "-m", tmp_path / "old", "--no-features")
    lines = [json.loads(t) for t in result.stdout.splitlines()]
    assert [line["decision"] for line in lines] == [int(line["probability"] >= 0.5) for line in lines]


def test_a_store_without_times_is_timed_by_the_frame_rate_it_is_told(cli, tmp_path):
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps(legacy_items(synthetic_store(4, 20, seed=2))))
    result = cli("eval", legacy, "-o", tmp_path / "run", "--split-by", "stream", "--splits", "2", "--frame-rate", "10")
    assert result.exit_code == 0, result.stderr
    n = len(json.loads(legacy.read_text()))
    assert f"{legacy}: {n} of {n} frames carry no time; time_s = frame number / 10 (--frame-rate to change)" in (
        result.stderr
    )
    streams = json.loads((tmp_path / "run" / "metrics.json").read_text())["results"][1]["streams"]
    # synthetic frames are 5 apart: at 10 frames a second, 0.5 s
    first = streams["streams"][0]
    assert first["duration_s"] == pytest.approx(0.5 * first["n_frames"])


def test_a_choice_no_inner_fold_can_make_says_why(cli, tmp_path):
    # four videos, one with handovers: the inner fold holding it out trains on one class
    store = synthetic_store(4, 40)
    frames = [
        record.model_copy(update={"label": 0}) if record.video_name != "video00" else record for record in store.frames
    ]
    path = write_store(store.model_copy(update={"frames": frames}), tmp_path / "feats.json")
    result = cli("train", path, "-o", tmp_path / "run")
    assert result.exit_code == 0, result.stderr
    assert result.stderr.splitlines()[-1] == (
        "decision: window 1, per frame (inner fold 2 of 4 could not be fitted: the training frames hold one class only "
        "(after the no-object rule); label both classes)"
    )
    two = write_store(synthetic_store(2, 20), tmp_path / "two.json")
    result = cli("train", two, "-o", tmp_path / "run2")
    assert (
        result.stderr.splitlines()[-1] == "decision: window 1, per frame (too few training videos to choose on streams)"
    )


@pytest.mark.parametrize("value", ["0", "5e-324", "1e-320", "1e-300", "20000"])
@pytest.mark.parametrize("command", ["predict", "train", "eval"])
def test_a_frame_rate_out_of_bounds_is_one_line_before_anything_is_written(cli, tmp_path, trained, command, value):
    store, out = trained["store"], tmp_path / "out"
    args = {
        "predict": ["predict", store, "-m", trained["run"]],
        "train": ["train", store, "-o", out, "--method", "logreg"],
        "eval": ["eval", store, "-o", out, "--split-by", "stream", "--method", "logreg"],
    }[command]
    result = cli(*args, "--frame-rate", value)
    assert (result.exit_code, result.stdout, out.exists()) == (1, "", False)
    assert result.stderr == (
        f"error: --frame-rate {value}: must be 0.001 to 10000 frames per second (one frame in 1000 s to beyond any "
        "camera)\n"
    )


def test_inner_streams_hold_whole_training_videos_only(trained):
    frames = [r for r in FeatureStore.model_validate_json(trained["store"].read_text()).frames if r.label is not None]
    link_videos(frames)
    seen = []

    def fit(records, config, store_dir, reporter):
        seen.append({r.video_name for r in records})
        return type("Half", (), {"config": config, "predict_proba": lambda self, rs: np.full(len(rs), 0.5)})()

    streams = decisions.inner_streams(frames, make_config(), fit, None)
    assert len(seen) == decisions.INNER_FOLDS
    for stream in streams:
        held = set(stream.sources)
        assert not held & seen[stream.split]  # no video of a stream was fitted on by its model
    assert summarise_streams([judge(s, [0.5] * len(s.records), SmoothingConfig(), True, 1) for s in streams]).n_streams


def test_train_holds_out_other_folds_than_eval_with_the_same_seed(tmp_path):
    # else train's decision line on all videos is in-sample on `eval --seed S`'s streams
    frames = [r for r in FeatureStore.model_validate_json(pure_store(tmp_path, 10).read_text()).frames]
    for seed in (0, 1, 2):
        outer = {frozenset(split.test) for split in make_splits(frames, "video", 5, seed).splits}
        inner = {frozenset(split.test) for split in decisions.inner_splits(frames, seed)}
        assert inner != outer and len(inner) == 5


def test_judged_starts_are_the_onset_detectors_edges_the_first_frame_included(tmp_path):
    frames = FeatureStore.model_validate_json(pure_store(tmp_path).read_text()).frames
    parts = [[r for r in frames if r.video_name == name] for name in ("video02", "video01")]
    stream = splice(parts, "s")
    link_videos(stream)
    on = [1, 1, 0, 1] * (len(stream) // 4)
    on += [1] * (len(stream) - len(on))
    sources = [r.video_name for part in parts for r in part]
    judged = judge(InnerStream("s", 0, stream, sources, {}), np.asarray(on, np.float32), SmoothingConfig(), False, 1)
    events = onset_events(on, [r.frame for r in stream], [r.time_s for r in stream], "s")
    starts = [event["frame"] for event in events if event["event"] == "handover_start"]
    assert starts[:3] == [0, 3, 7]
    assert judged.start_events == len(starts) == len(stream) // 4 * 2 - (len(stream) // 4 - 1)
    assert judged.false_starts == sum(1 for frame in starts if frame < len(parts[0]))


# --- frame times, any order, gaps, repeats, mixed ----------------------------------------------------------------

N_FRAMES = 8
ANY_TIME = st.one_of(
    st.none(),
    st.floats(min_value=-1.0, max_value=2e9, allow_nan=False),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e-6, 1e9, float("inf"), float("nan")]),
)
GAP = st.one_of(st.floats(min_value=0.0, max_value=1e8), st.sampled_from([0.0, 5e-324, 1e-3, 0.2]))
INCREASING = st.tuples(
    st.floats(min_value=0.0, max_value=2e8), st.lists(GAP, min_size=N_FRAMES - 1, max_size=N_FRAMES - 1)
).map(lambda drawn: list(itertools.accumulate(drawn[1], initial=drawn[0])))
FRAME_TIMES = st.one_of(
    st.lists(ANY_TIME, min_size=N_FRAMES, max_size=N_FRAMES), INCREASING, st.just([None] * N_FRAMES)
)
RULE = ["--smoothing", "hysteresis", "--min-duration", "0.2"]
TIMED_KEYS = ("time", "time_s", "negative_minutes", "false_starts_per_minute")


def _times_hold(value, key: str = "") -> None:
    """Every number finite; every time, duration and rate of time non-negative."""
    if isinstance(value, dict):
        for name, item in value.items():
            _times_hold(item, name)
    elif isinstance(value, list):
        for item in value:
            _times_hold(item, key)
    elif isinstance(value, float):
        assert math.isfinite(value), key
        assert value >= 0 or not (key in TIMED_KEYS or key.endswith("_s")), (key, value)


def _valid(times: list) -> bool:
    if all(time is None for time in times):
        return True
    finite = all(time is not None and math.isfinite(time) and 0 <= time <= 1e9 for time in times)
    return finite and all(later > earlier for earlier, later in itertools.pairwise(times))


# eval's examples each run a whole eval (10 s together): behind `slow`, as eval's other end-to-end runs are
@pytest.mark.parametrize("command", ["predict", pytest.param("eval", marks=pytest.mark.slow), "train"])
@settings(max_examples=8, deadline=None)
@given(times=FRAME_TIMES, order=st.permutations(range(N_FRAMES)))
def test_any_frame_times_give_finite_times_or_one_error_line(trained, command, times, order):
    base = synthetic_store(4, N_FRAMES, seed=3, p_bad=0.0).model_dump(mode="json")
    video = [frame for frame in base["frames"] if frame["video_name"] == "video00"]
    for frame, time_s in zip(video, times, strict=True):
        frame["time_s"] = time_s
    base["frames"][: len(video)] = [video[i] for i in order]
    with tempfile.TemporaryDirectory() as folder, mock.patch.object(Figure, "savefig"):
        store, out = Path(folder) / "feats.json", Path(folder) / "out"
        store.write_text(json.dumps(base))
        args = {
            "predict": ["predict", store, "-m", trained["run"], *RULE],
            "eval": ["eval", store, "-o", out, "--split-by", "stream", "--splits", "2", "--method", "logreg", *RULE],
            "train": ["train", store, "-o", out, "--method", "logreg"],
        }[command]
        result = Cli()(*args)
        if not _valid(times):
            assert (result.exit_code, result.stdout) == (1, "")
            assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1, result.stderr
            return
        assert result.exit_code == 0, result.stderr
        for line in result.stdout.splitlines():
            _times_hold(json.loads(line))
        if command != "predict":
            _times_hold(json.loads((out / "metrics.json").read_text()))


def judged_candidate(name: str, decisions_: list[int]) -> decisions.Candidate:
    """A candidate judged on one tiny stream at 1 fps: 10 s without an offer, then a 10-s offer."""
    labels = [0] * 10 + [1] * 10
    starts = [i for i, d in enumerate(decisions_) if d and not (i and decisions_[i - 1])]
    outcome = stream_outcome("s", 0, ["n"] * 10 + ["p"] * 10, list(map(float, range(20))), labels, decisions_, starts)
    return decisions.Candidate(name, SmoothingConfig(), summarise_streams([outcome]))


def on(*runs: tuple[int, int]) -> list[int]:
    """20 decisions, 1 over each [first, end) of `runs`."""
    return [int(any(first <= i < end for first, end in runs)) for i in range(20)]


FAST = judged_candidate("fast", on((2, 3), (10, 20)))  # a false start in 10 s (360 an hour), the offer at once
STEADY = judged_candidate("steady", on((11, 20)))  # no false start, the offer after 1 s (a hit)
LATE = judged_candidate("late", on((14, 20)))  # no false start, the offer after 4 s (no hit)
TOGGLING = judged_candidate("toggling", on((1, 2), (4, 5), (10, 20)))


def test_the_fastest_candidate_within_the_budget_wins():
    assert [c.per_hour for c in (FAST, STEADY, LATE, TOGGLING)] == pytest.approx([360.0, 0.0, 0.0, 720.0], rel=1e-5)
    everyone = [LATE, TOGGLING, STEADY, FAST]
    assert decisions.within_budget(everyone, 360.0) == (FAST, True)  # within: the fastest, recall 1 and 0 s
    assert decisions.within_budget(everyone, 359.9) == (STEADY, True)  # a hit beats the later start
    assert decisions.within_budget([LATE, STEADY], 0.0) == (STEADY, True)
    assert decisions.within_budget([LATE], 0.0) == (LATE, True)


def test_no_candidate_within_the_budget_chooses_the_fewest_false_alarms_and_says_so():
    assert decisions.within_budget([TOGGLING, FAST], 100.0) == (FAST, False)
    choice = DecisionChoice(
        window=1, smoothing=SmoothingConfig(), latency_budget_s=1.5, candidates=2, cost=1.0, inner=FAST.summary,
        false_alarms_per_hour=100.0, within_budget=False,
    )  # fmt: skip
    assert decisions.over_budget_line(choice) == (
        "decision: no candidate of 2 kept within 100 false alarms per hour on the inner streams; chose the one of "
        "fewest (360.0 per hour)"
    )
    assert decisions.over_budget_line(choice.model_copy(update={"within_budget": True})) is None
    assert decision_line(choice).startswith(
        "decision: window 1, per frame; the fewest false alarms of 2 on 1 streams of training videos (budget 100 "
        "false alarms per hour): median onset 0.0 s"
    )
    recorded = decisions.budget_choice([TOGGLING, FAST, STEADY], 100.0)
    assert (recorded.window, recorded.within_budget, recorded.inner_false_alarms_per_hour) == ("steady", True, 0.0)
    assert (recorded.inner_recall, recorded.inner_fresh_onset_median_s) == (1.0, 1.0)


def test_train_within_a_budget_records_it_in_the_metrics_the_config_and_the_model(trained, cli, tmp_path):
    run = tmp_path / "run"
    result = cli("train", trained["store"], "-o", run, "--false-alarms-per-hour", "0")
    assert result.exit_code == 0, result.stderr
    choice = DecisionChoice.model_validate(json.loads((run / "metrics.json").read_text())["decision"])
    assert choice.false_alarms_per_hour == 0.0 and choice.within_budget is not None
    assert [b.false_alarms_per_hour for b in choice.budgets] == [0.0, *decisions.BUDGETS_PER_HOUR]
    lines = [line for line in result.stderr.splitlines() if line.startswith("decision: ")]
    fewest = 60 * decisions.false_alarms_per_minute(choice.inner)
    assert ("(budget 0 false alarms per hour)" in lines[0]) and (fewest == 0.0) == choice.within_budget
    if not choice.within_budget:
        assert lines[1] == (
            f"decision: no candidate of 288 kept within 0 false alarms per hour on the inner streams; chose the one "
            f"of fewest ({fewest:.1f} per hour)"
        )
    assert json.loads((run / "config.json").read_text())["train"]["false_alarms_per_hour"] == 0.0
    checkpoint = torch.load(run / "model.pt", weights_only=True)["config"]
    assert (checkpoint["false_alarms_per_hour"], checkpoint["window"]) == (0.0, choice.window)
    # the default stays the event cost, and says so
    default = trained["metrics"].decision
    assert (default.false_alarms_per_hour, default.within_budget, len(default.budgets)) == (None, None, 5)


@pytest.mark.parametrize(
    ("extra", "line"),
    [
        (("-1",), "--false-alarms-per-hour -1: must be in [0, 3600]"),
        (("3601",), "--false-alarms-per-hour 3601: must be in [0, 3600]"),
        (("nan",), "--false-alarms-per-hour nan: must be a finite number"),
        (("1e400",), "--false-alarms-per-hour 1e400: must be a finite number"),
        (("30", "--window", "1", "--smoothing", "none"), "--false-alarms-per-hour 30: a budget the decision is chosen "
         "within; leave --window or --smoothing at auto (the default for hgb and logreg)"),
        (("30", "--method", "mlp"), "--false-alarms-per-hour 30: a budget the decision is chosen within; leave "
         "--window or --smoothing at auto (the default for hgb and logreg)"),
    ],
)  # fmt: skip
@pytest.mark.parametrize("command", ["train", "eval"])
def test_a_budget_out_of_bounds_or_with_nothing_to_choose_is_one_line(cli, trained, tmp_path, command, extra, line):
    out = tmp_path / "out"
    result = cli(command, trained["store"], "-o", out, "--false-alarms-per-hour", *extra)
    assert (result.exit_code, result.stdout, result.stderr, out.exists()) == (1, "", f"error: {line}\n", False)


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6)))
def test_any_budget_is_kept_within_its_bounds_or_refused_in_one_line(value):
    try:
        config = make_config(false_alarms_per_hour=value)
    except ConfigError as err:
        assert str(err).startswith(f"false_alarms_per_hour {value!r}: must be ")
        assert not (math.isfinite(value) and 0 <= value <= 3600)
        return
    assert config.false_alarms_per_hour == value and 0 <= value <= 3600


def test_a_config_and_a_decision_from_before_budgets_still_load():
    old = make_config().model_dump(mode="json")
    del old["false_alarms_per_hour"]
    assert TrainConfig.stored(old).false_alarms_per_hour is None
    choice = {"window": 1, "smoothing": {"method": "none"}, "latency_budget_s": 1.5, "candidates": 0, "cost": None}
    loaded = DecisionChoice.model_validate(choice)
    assert (loaded.false_alarms_per_hour, loaded.within_budget, loaded.budgets) == (None, None, [])
