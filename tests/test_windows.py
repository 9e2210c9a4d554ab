"""Decision windows (`--window`): exact window means in frames and in seconds, the automatic choice made on training
videos only, and the same numbers from a store, a saved model and a video fed a frame at a time."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from helpers import BOX, frame
from hypothesis import example, given, settings
from hypothesis import strategies as st

from handover_cli.config import (
    EvalOptions,
    PredictConfig,
    SmoothingConfig,
    check_window,
    decision_defaults,
    parse_window,
)
from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import ConfigError
from handover_cli.learning import decisions
from handover_cli.learning.decisions import choose_decision
from handover_cli.learning.fitting import fit_method
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.methods import BARE_FITS, load_predictor
from handover_cli.learning.mlp import History
from handover_cli.learning.option_values import make_config
from handover_cli.learning.temporal import Smoother
from handover_cli.learning.windows import WindowedPredictor, evidence_weight, in_window, is_evidence, window_means
from handover_cli.schemas import Decided, FeatureStore, FrameRecord, RunConfig, TrainConfig
from handover_cli.session.classify import PredictSession
from handover_cli.stages.evaluate import evaluate
from handover_cli.stages.train import train


def record(video: str, index: int, label: int, with_object: bool = True, fps: float = 3.0) -> FrameRecord:
    made = frame(objects=(BOX,) if with_object else (), label=label)
    return made.model_copy(update={"video_name": video, "frame": index, "time_s": index / fps})


class Given:
    """A fake fitted model: each frame's probability is given by key."""

    def __init__(self, config: TrainConfig, probabilities: dict[str, float]):
        self.config, self.history, self.decision = config, History(), None
        self.probabilities = probabilities

    def predict_proba(self, records):
        return np.asarray([self.probabilities[r.key] for r in records], dtype=np.float32)


def linked(records: list[FrameRecord]) -> list[FrameRecord]:
    link_videos(records)
    return records


def test_a_window_is_the_mean_over_the_frame_and_the_ones_before_it_in_its_video():
    records = linked([record("a", i, 1, with_object=i != 2) for i in range(5)] + [record("b", 0, 0), record("b", 1, 0)])
    given = dict(zip(map(id, records), [0.2, 0.4, 0.9, 0.6, 1.0, 0.1, 0.3], strict=True))
    # under the no-object rule a frame without an object is 0 and stays out of the windows around it
    assert window_means(records, 3, given, no_object_rule=True).tolist() == pytest.approx(
        [0.2, 0.3, 0.0, 0.5, 0.8, 0.1, 0.2]
    )
    assert window_means(records, 3, given, no_object_rule=False).tolist() == pytest.approx(
        [0.2, 0.3, 0.5, 1.9 / 3, 2.5 / 3, 0.1, 0.2]
    )
    assert window_means(records, 1, given, no_object_rule=False).tolist() == pytest.approx(list(given.values()))


@settings(max_examples=60, deadline=None)
@given(
    probabilities=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30),
    present=st.lists(st.booleans(), min_size=30, max_size=30),
    window=st.integers(1, 50),
    rule=st.booleans(),
)
def test_a_window_mean_stays_within_the_probabilities_of_its_window(probabilities, present, window, rule):
    records = linked([record("a", i, 1, with_object=present[i]) for i in range(len(probabilities))])
    given_ = dict(zip(map(id, records), probabilities, strict=True))
    means = window_means(records, window, given_, no_object_rule=rule)
    for row, mean in enumerate(means):
        if rule and not present[row]:
            assert mean == 0.0
            continue
        start = max(0, row - window + 1)
        inside = [probabilities[i] for i in range(start, row + 1) if present[i] or not rule]
        assert min(inside) - 1e-6 <= mean <= max(inside) + 1e-6
        assert 0.0 <= mean <= 1.0


@pytest.mark.parametrize("fps", [3.0, 30.0, 29.97])
def test_a_window_in_seconds_spans_the_same_time_at_any_frame_rate(fps):
    records = linked([record("a", i, 1, fps=fps) for i in range(int(3 * fps))])
    last = records[-1]
    # the frames less than 1 s older than the last one: 3 at 3 fps, 30 at 30 fps
    assert len(in_window(last, "1s")) == round(fps) and len(in_window(last, 1)) == 1
    assert all(last.time_s - r.time_s < 1.0 for r in in_window(last, "1s"))
    given = {id(r): float(i % 2) for i, r in enumerate(records)}
    means = window_means(records, "2s", given, no_object_rule=True)
    # the time-weighted mean over the last 2 s of the last frame's span, each frame standing until the next
    end = len(records) / fps
    covered = [max(0.0, min((i + 1) / fps, end) - max(i / fps, end - 2.0)) for i in range(len(records))]
    assert means[-1] == pytest.approx(sum(w * (i % 2) for i, w in enumerate(covered)) / 2.0, abs=1e-6)


def test_a_windowed_predictor_reaches_back_to_frames_it_was_not_given():
    records = linked([record("a", i, 1) for i in range(4)])
    config = make_config(method="hgb", window=2)
    predictor = WindowedPredictor(Given(config, {r.key: p for r, p in zip(records, [0.0, 0.2, 0.4, 1.0], strict=True)}))
    # only the last frame is asked for: its window still holds the frame before it
    assert predictor.predict_proba(records[3:]).tolist() == pytest.approx([0.7])


def clips(labels_of, n_videos: int = 6, n_frames: int = 60) -> list[FrameRecord]:
    return linked([record(f"v{v}", i, labels_of(v, i)) for v in range(n_videos) for i in range(n_frames)])


def noisy_fit(noise: float):
    """A fake method whose probability is the label, plus seeded noise, clipped to [0, 1]."""

    def fit(records, config, store_dir, reporter):
        del store_dir, reporter

        class Noisy:
            def __init__(self):
                self.config, self.history, self.decision = config, History(), None

            def predict_proba(self, test):
                rng = np.random.default_rng([r.frame for r in test][:1] or [0])
                labels = np.asarray([r.label for r in test], dtype=np.float32)
                return np.clip(labels + rng.normal(0, noise, len(test)), 0, 1).astype(np.float32)

        return Noisy()

    return fit


def test_auto_smooths_over_flickering_frames_when_labels_hold_for_whole_videos():
    records = clips(lambda v, i: v % 2)
    choice = choose_decision(records, make_config(), noisy_fit(0.45), None)
    # per frame, noise this large makes many false starts: the choice averages or smooths it away
    assert choice.candidates == len(decisions.WINDOWS) * len(decisions.RULES)
    assert (choice.window, choice.smoothing.method) != (1, "none")
    assert choice.inner.false_starts_per_minute < 1.0 and choice.inner.onset.misses == 0


def test_auto_decides_per_frame_when_every_frame_is_right():
    records = clips(lambda v, i: v % 2)
    choice = choose_decision(records, make_config(), noisy_fit(0.0), None)
    assert (choice.window, choice.smoothing.method, choice.inner.onset.median_s) == (1, "none", 0.0)


def test_auto_with_too_few_videos_decides_per_frame():
    records = clips(lambda v, i: i % 2, n_videos=2)
    choice = choose_decision(records, make_config(), noisy_fit(0.1), None)
    assert (choice.window, choice.smoothing.method, choice.candidates, choice.inner) == (1, "none", 0, None)


def test_eval_chooses_each_window_from_that_splits_training_videos_only(monkeypatch, tmp_path):
    store = write_store(synthetic_store(12, 10, seed=0), tmp_path / "feats.json")
    original, fits = BARE_FITS["hgb"], []

    def spy(records, config, store_dir, reporter):
        fits.append(({r.key for r in records}, config.window))
        return original(records, config, store_dir, reporter)

    monkeypatch.setitem(BARE_FITS, "hgb", spy)
    metrics = evaluate(store, tmp_path / "eval", EvalOptions(split_by="video", splits=2, jobs=1))["video"]
    splits = json.loads((tmp_path / "eval" / "splits.json").read_text())["splits"]
    # per split: one fit per inner fold (window 1), then the final fit with the chosen window
    assert len(fits) == 2 * (decisions.INNER_FOLDS + 1)
    for index, split in enumerate(splits):
        inner, final = fits[index * 6 : index * 6 + 5], fits[index * 6 + 5]
        assert all(keys <= set(split["train"]) and window == 1 for keys, window in inner)
        assert final[0] == set(split["train"]) and final[1] in decisions.WINDOWS
        assert metrics.results[0].splits[index].window == final[1]
        assert metrics.results[0].splits[index].smoothing in decisions.RULES


@pytest.fixture(scope="module")
def store_records(tmp_path_factory) -> list[FrameRecord]:
    store = synthetic_store(4, 30, seed=3)
    records = [r for r in store.frames if r.ok and r.label is not None]
    return linked(records)


def test_a_windowed_model_gives_the_same_numbers_saved_and_a_frame_at_a_time(store_records, tmp_path):
    predictor = fit_method(store_records, make_config(window=5), tmp_path / "feats.json", QUIET)
    assert isinstance(predictor, WindowedPredictor) and predictor.config.window == 5
    video = [r for r in store_records if r.video_name == store_records[0].video_name]
    expected = predictor.predict_proba(video)
    base = predictor.base.predict_proba(video)
    present = np.asarray([r.object_detection.selected is not None for r in video])
    # the fifth frame's window: itself and the four before it (those with an object)
    assert present[:5].all() and expected[4] == pytest.approx(base[:5].mean())

    predictor.save(tmp_path / "run")
    loaded = load_predictor(tmp_path / "run")
    assert loaded.config.window == 5
    np.testing.assert_allclose(loaded.predict_proba(video), expected, rtol=1e-6)

    out = io.StringIO()
    session = PredictSession(loaded, PredictConfig(model=tmp_path / "run", events=False), out, None)
    for each in video:
        decoded = each.model_copy()
        decoded.previous = None  # as a frame freshly decoded from the video
        session.run([decoded], None, [None], from_video=True)
    streamed = [json.loads(line)["probability"] for line in out.getvalue().splitlines()]
    np.testing.assert_allclose(streamed, expected, rtol=1e-6)


def test_a_stream_asks_the_model_once_per_frame(store_records):
    asked = []

    class Counting(Given):
        def predict_proba(self, records):
            asked.extend(r.key for r in records)
            return super().predict_proba(records)

    video = [r for r in store_records if r.video_name == store_records[0].video_name]
    predictor = WindowedPredictor(Counting(make_config(window=10), {r.key: 0.5 for r in video}))
    for index in range(len(video)):
        predictor.predict_proba(video[index : index + 1])
    assert asked == [r.key for r in video]


def test_the_default_decision_is_chosen_for_the_quick_methods_and_per_frame_for_the_paper():
    assert (make_config().window, make_config().smoothing) == ("auto", "auto")
    assert make_config(method="logreg").window == "auto"
    assert (make_config(method="mlp").window, make_config(method="mlp").smoothing) == (1, None)
    assert make_config(preset="paper").window == 1
    assert decision_defaults("default", "e2e-resnet50") == {"window": 1, "smoothing": None}
    # a checkpoint or run config from before windows and rules loads as deciding per frame
    old = TrainConfig.model_validate({"representation": "relative", "method": "mlp"})
    assert (old.window, old.smoothing) == (1, None)


SPANS = "must be auto, a number of frames from 1 to 1000, or seconds from 0.001s to 600s"
SPELLING = "give a number of frames (1 = per frame), seconds such as 1.5s, or auto"


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("0", f"error: --window 0: {SPANS}"),
        ("5000", f"error: --window 5000: {SPANS}"),
        ("0s", f"error: --window '0s': {SPANS}"),
        ("601s", f"error: --window '601s': {SPANS}"),
        ("soon", f"error: --window 'soon': {SPELLING}"),
        ("²", f"error: --window '²': {SPELLING}"),
        ("1.5 s", f"error: --window '1.5 s': {SPELLING}"),
        ("1,5s", f"error: --window '1,5s': {SPELLING}"),
    ],
)
@pytest.mark.parametrize("command", ["train", "eval"])
def test_a_bad_window_is_one_line(cli, tmp_path, command, value, message):
    store = write_store(FeatureStore(frames=[]), tmp_path / "feats.json")
    result = cli(command, store, "-o", tmp_path / "run", "--window", value)
    assert result.exit_code == 1
    assert result.stderr == message + "\n"
    assert not (tmp_path / "run").exists()


@given(st.text(alphabet="0123456789.s auto²,", max_size=8))
@example("0.0011s")  # once spelled to the millisecond: 0.001s
@example("600.00s")
@settings(max_examples=300, deadline=None)
def test_a_window_typed_is_read_as_the_config_reads_it(text):
    # One reading of a window's spelling: what --window takes is what a config holds, bounded by the config alone.
    try:
        window = parse_window(text)
    except ConfigError as err:
        assert (err.field, err.problem, err.value) == ("window", SPELLING, text)
        return
    if isinstance(window, str):
        assert window == text.strip()
    try:
        held = check_window(window)
    except ValueError as err:
        assert str(err) == SPANS
        return
    assert held == window or (isinstance(window, str) and float(held[:-1]) == float(window[:-1]))
    assert parse_window(str(held)) == held


def test_a_config_takes_no_window_as_text_it_would_not_hold():
    # config.json and the API hold frames as a number: "10" as text, or blanks around a window, are refused there.
    for window in ("10", " 1.5s", "1.5s ", "soon"):
        with pytest.raises(ValueError, match=f"^{SPANS}$"):
            check_window(window)
    assert (check_window("1.50s"), check_window(10), check_window("auto")) == ("1.5s", 10, "auto")


def test_by_frame_a_test_frames_window_holds_test_frames_only(monkeypatch, tmp_path):
    # A model that has memorised its training frames (as near-duplicates are, in-sample) and knows nothing of
    # the others: by frame, every test frame's window must give 0.5, whatever training frames lie between them.
    store = write_store(synthetic_store(4, 40, seed=1), tmp_path / "feats.json")

    def memorise(records, config, store_dir, reporter):
        del store_dir, reporter
        seen = {record.key: float(record.label) for record in records}
        return Given(config, seen)

    class Given(dict):
        def __init__(self, config, seen):
            super().__init__(seen)
            self.config, self.history, self.decision = config, History(), None

        def predict_proba(self, records):
            return np.asarray([self.get(r.key, 0.5) for r in records], dtype=np.float32)

    monkeypatch.setitem(BARE_FITS, "hgb", memorise)
    for protocol in ("frame", "paper"):
        metrics = evaluate(
            store,
            tmp_path / protocol,
            EvalOptions(split_by=protocol, splits=2),
            overrides={"window": 5, "no_object_rule": False},
        )
        for result in metrics[protocol].results:
            assert all(split.roc_auc == 0.5 for split in result.splits), (protocol, result.scoring)


@pytest.mark.parametrize("repeat", [3, 10])
def test_a_window_in_seconds_is_the_same_when_each_frame_is_repeated(repeat):
    probabilities = [0.1, 0.9, 0.9, 0.2, 0.7, 1.0, 0.0, 0.4, 0.8, 0.8]
    slow = linked([record("a", i, 1) for i in range(len(probabilities))])
    fast = linked([record("a", i, 1, fps=3.0 * repeat) for i in range(len(probabilities) * repeat)])
    slow_means = window_means(slow, "1s", dict(zip(map(id, slow), probabilities, strict=True)), True)
    fast_given = {id(r): probabilities[i // repeat] for i, r in enumerate(fast)}
    fast_means = window_means(fast, "1s", fast_given, True)
    # each original frame's last copy ends where the original frame's span ends: the same last second, the same mean
    assert fast_means[repeat - 1 :: repeat].tolist() == pytest.approx(slow_means.tolist(), abs=1e-6)
    # the copies in between move from one original frame's mean to the next
    for row in range(1, len(probabilities)):
        inside = fast_means[row * repeat : (row + 1) * repeat]
        low, high = sorted(slow_means[row - 1 : row + 1])
        assert np.all((inside >= low - 1e-6) & (inside <= high + 1e-6))


@pytest.mark.parametrize("repeat", [3, 10])
def test_frames_without_an_object_in_a_window_decide_alike_at_any_copy_rate(repeat):
    # on, then p 0, no object for 1 s, p 0 and 1 again: the mean's path between frames bends as the frames with no
    # object leave the window; a straight line between frames' means at 3 fps turned off there, the copies did not
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5)
    signal = [1, 1, 1, 1, 1, 1, 0, None, None, None, 0, 1, 1, 1, 1, 1]

    def switches(repeat: int) -> list[tuple[int, float]]:
        at = [signal[i // repeat] for i in range(len(signal) * repeat)]
        rows = linked([record("a", i, 1, with_object=p is not None, fps=3.0 * repeat) for i, p in enumerate(at)])
        means = window_means(rows, "1s", {id(r): float(p or 0) for r, p in zip(rows, at, strict=True)}, True)
        smoother = Smoother(rule, ramps=True)
        decided = [
            (smoother.update(float(m), r.time_s, is_evidence(r, True), evidence_weight(r, "1s", True))[1], r.time_s)
            for r, m in zip(rows, means, strict=True)
        ]
        return [(d, t) for (d, t), (before, _) in zip(decided, [(0, 0.0), *decided], strict=False) if d != before]

    expected = switches(1)
    assert [d for d, _ in expected] == [d for d, _ in switches(repeat)] == [1]
    assert abs(expected[0][1] - switches(repeat)[0][1]) < 1 / 3


def test_config_json_records_the_window_and_rule_as_asked_and_as_chosen(tmp_path):
    store = write_store(synthetic_store(6, 12, seed=1), tmp_path / "feats.json")
    metrics = train(store, tmp_path / "run", make_config(), QUIET)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert (saved["train"]["window"], saved["train"]["smoothing"]) == ("auto", "auto")
    chosen = metrics.decision
    assert saved["decided"] == {"window": chosen.window, "smoothing": chosen.smoothing.model_dump()}
    # given, the rule is recorded as given and as used; a config.json from before `decided` still loads
    rule = SmoothingConfig(method="hysteresis", on=0.7, off=0.3, min_duration=0.5)
    train(store, tmp_path / "given", make_config(window="1s", smoothing=rule), QUIET)
    given = RunConfig.model_validate_json((tmp_path / "given" / "config.json").read_text())
    assert given.decided == Decided(window="1s", smoothing=rule) and given.train.smoothing == rule
    del saved["decided"]
    assert RunConfig.model_validate(saved).decided is None


@pytest.mark.parametrize("repeat", [3, 10])
def test_a_crossing_in_a_videos_second_frame_is_where_a_copy_sees_it(repeat):
    # 0.7, then 0.9: the 1-s mean moves from 0.7 (the first frame alone, over the 1/3 s it has stood for when the
    # second arrives) to 0.8 and crosses 0.75 at 4/9 s, so a 0.3-s hold is met at 0.744 s: at 3 fps by the frame
    # of 2/3 s (its span reaches it), not by the frame of 1/3 s as though the mean crossed where its span began
    rule = SmoothingConfig(method="hysteresis", on=0.75, off=0.3, min_duration=0.3)
    signal = [0.7, 0.9, 0.9, 0.9]

    def first_on(repeat: int) -> float:
        rows = linked([record("a", i, 1, fps=3.0 * repeat) for i in range(len(signal) * repeat)])
        means = window_means(rows, "1s", {id(r): signal[i // repeat] for i, r in enumerate(rows)}, True)
        smoother = Smoother(rule, ramps=True)
        decided = [
            (smoother.update(float(m), r.time_s, True, evidence_weight(r, "1s", True))[1], r.time_s)
            for r, m in zip(rows, means, strict=True)
        ]
        return next(t for d, t in decided if d)

    assert first_on(1) == pytest.approx(2 / 3)
    assert abs(first_on(repeat) - first_on(1)) < 1 / 3
