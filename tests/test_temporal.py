from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from handover_cli.config import build
from handover_cli.console import QUIET
from handover_cli.errors import ConfigError
from handover_cli.learning.fitting import usable_frames
from handover_cli.learning.inputs import link_videos
from handover_cli.learning.methods import BARE_FITS
from handover_cli.learning.option_values import make_config
from handover_cli.learning.streams import splice
from handover_cli.learning.temporal import (
    OnsetDetector,
    Smoother,
    SmoothingConfig,
    describe,
    ema,
    hysteresis,
    onset_events,
)
from handover_cli.learning.windows import evidence_weight, is_evidence, window_means


def test_ema_exact_sequence():
    assert ema([1.0, 0.0, 0.0, 1.0], alpha=0.5) == [1.0, 0.5, 0.25, 0.625]


def test_ema_starts_at_the_first_value_and_alpha_one_is_identity():
    assert ema([0.2, 0.8, 0.4], alpha=1.0) == [0.2, 0.8, 0.4]
    assert ema([], alpha=0.3) == []


def test_ema_decisions_use_the_threshold():
    smoother = Smoother(SmoothingConfig(method="ema", ema_alpha=0.5, threshold=0.5))
    steps = [smoother.update(p) for p in [0.0, 1.0, 1.0, 0.0, 0.0]]
    assert steps == [(0.0, 0), (0.5, 1), (0.75, 1), (0.375, 0), (0.1875, 0)]


def test_hysteresis_needs_min_frames_in_a_row_to_switch_on_and_off():
    probabilities = [0.7, 0.7, 0.2, 0.7, 0.7, 0.7, 0.5, 0.3, 0.5, 0.3, 0.3, 0.3, 0.9]
    expected = [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0, 0]
    assert hysteresis(probabilities, on=0.6, off=0.4, min_frames=3) == expected


def test_hysteresis_min_frames_one_is_a_two_threshold_switch():
    assert hysteresis([0.5, 0.6, 0.5, 0.4, 0.39, 0.5], on=0.6, off=0.4, min_frames=1) == [0, 1, 1, 1, 0, 0]


def test_no_smoothing_thresholds_each_frame():
    smoother = Smoother(SmoothingConfig(threshold=0.5))
    assert [smoother.update(p) for p in [0.49, 0.5, 0.9]] == [(None, 0), (None, 1), (None, 1)]


def test_onset_events_exact():
    events = onset_events([1, 1, 0, 0, 1], frames=[0, 5, 10, 15, 20], times=[0.0, 0.5, 1.0, 1.5, 2.0], video_name="v")
    assert events == [
        {"event": "handover_start", "time": 0.0, "frame": 0, "video_name": "v"},
        {"event": "handover_end", "time": 1.0, "frame": 10, "video_name": "v"},
        {"event": "handover_start", "time": 2.0, "frame": 20, "video_name": "v"},
    ]


def test_no_events_while_off_and_none_at_the_end_of_a_video_still_on():
    assert onset_events([0, 0, 0], [0, 1, 2], [None, None, None], "v") == []
    detector = OnsetDetector("v")
    assert detector.update(1, 3, None) == {"event": "handover_start", "time": None, "frame": 3, "video_name": "v"}
    assert detector.update(1, 4, None) is None


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"method": "median"}, "method 'median': must be 'none', 'ema' or 'hysteresis'"),
        ({"ema_alpha": 0.0}, "ema_alpha 0.0: must be in (0, 1]"),
        ({"on": 0.3, "off": 0.4}, "off 0.4: must not exceed the on threshold (0.3)"),
        ({"min_frames": 0}, "min_frames 0: must be 1 to 1000"),
    ],
)
def test_bad_smoothing_settings_name_the_field(kwargs, message):
    with pytest.raises(ConfigError) as err:
        build(SmoothingConfig, **kwargs)
    assert str(err.value) == message


def test_hysteresis_in_seconds_holds_as_long_at_any_frame_rate():
    rule = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_duration=1.0)
    for fps in (3.0, 30.0):
        smoother = Smoother(rule)
        times = [i / fps for i in range(int(3 * fps))]
        decisions = [smoother.update(0.9 if t >= 1.0 else 0.1, t)[1] for t in times]
        # above `on` from 1.0 s: on once it has held for 1 s, at the frame whose span reaches 2.0 s
        first_on = times[decisions.index(1)]
        assert first_on + 1 / fps == pytest.approx(2.0, abs=1e-6)


def copies(values: list[float], repeat: int) -> tuple[list[float], list[float]]:
    """3-fps values and the times of their copies, each frame repeated `repeat` times at 3 * repeat fps."""
    return [values[i // repeat] for i in range(len(values) * repeat)], [
        i / (3 * repeat) for i in range(len(values) * repeat)
    ]


def switches(rule: SmoothingConfig, values: list[float], times: list[float], ramps: bool = False) -> list[tuple]:
    smoother = Smoother(rule, ramps)
    decisions = [smoother.update(value, time)[1] for value, time in zip(values, times, strict=True)]
    return [(d, t) for d, t, before in zip(decisions, times, [0, *decisions], strict=False) if d != before]


@pytest.mark.parametrize("repeat", [1, 3, 10])
def test_a_hold_in_seconds_counts_each_frames_own_span(repeat):
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5)
    # above `on` for two frames at 3 fps (2/3 s, more than the hold) switches on; for one (1/3 s) it does not
    signal = [0.1, 0.9, 0.9, 0.1, 0.1, 0.1, 0.1, 0.9, 0.1, 0.1, 0.1]
    values, times = copies(signal, repeat)
    events = switches(rule, values, times)
    assert [d for d, _ in events] == [1, 0]
    # on within the second original frame above `on` (2/3 to 1 s), off within the second below `off` (4/3 to 5/3 s)
    (_, on), (_, off) = events
    assert 2 / 3 - 1e-6 <= on < 1.0 and 4 / 3 - 1e-6 <= off < 5 / 3


@pytest.mark.parametrize("repeat", [3, 10])
def test_window_means_switch_within_one_original_frame_at_any_copy_rate(repeat):
    # a ramp of window means (as `window_means` gives in seconds) crossing `on` inside a frame's span: every rate
    # switches at the moment the hold is met, each at its first frame whose span reaches it
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5)
    slow = [0.0, 0.5, 0.9, 0.9, 0.9, 0.9, 0.5, 0.1, 0.1, 0.1, 0.1]
    expected = switches(rule, slow, [i / 3 for i in range(len(slow))], ramps=True)
    # the same means at each original frame's end, moving linearly in between
    values = np.interp(np.arange(len(slow) * repeat) + 1, np.arange(len(slow)) * repeat + repeat, slow).tolist()
    times = [i / (3 * repeat) for i in range(len(slow) * repeat)]
    found = switches(rule, values, times, ramps=True)
    assert [d for d, _ in found] == [d for d, _ in expected] == [1, 0]
    assert all(abs(a - b) < 1 / 3 for (_, a), (_, b) in zip(found, expected, strict=True))


@pytest.mark.parametrize("repeat", [1, 3, 10])
def test_an_object_gone_counts_from_the_moment_missing_s_is_up_at_any_copy_rate(repeat):
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5, missing_s=1.0)
    # on for 2 s, no object from 2 s: gone (probability 0) from 3 s, so off 0.5 s later, at the frame of 10/3 s
    steps = [(1.0, True)] * 6 + [(0.0, False)] * 6
    smoother = Smoother(rule)
    times = [i / (3 * repeat) for i in range(len(steps) * repeat)]
    decided = [smoother.update(steps[i // repeat][0], time, steps[i // repeat][1])[1] for i, time in enumerate(times)]
    off = next(t for t, d, before in zip(times, decided, [0, *decided], strict=False) if before and not d)
    assert 10 / 3 - 1e-6 <= off < 11 / 3 - 1e-6


@pytest.mark.parametrize("repeat", [1, 10])
def test_a_hold_in_seconds_is_met_while_the_detector_misses_the_object(repeat):
    rule = SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5)
    # above `on` from 1/3 s, the object missed from 2/3 s: its value held, the hold is met inside the missed span
    # (at 5/6 s), so the decision is on at that frame, not at the next one with an object
    steps = [(0.1, True), (0.9, True), (0.0, False), (0.0, False)]
    smoother = Smoother(rule)
    times = [i / (3 * repeat) for i in range(len(steps) * repeat)]
    decided = [smoother.update(steps[i // repeat][0], t, steps[i // repeat][1])[1] for i, t in enumerate(times)]
    on = next(t for t, d in zip(times, decided, strict=True) if d)
    assert 2 / 3 - 1e-6 <= on < 1.0 and all(decided[times.index(on) :])


def test_ema_with_a_time_constant_decays_by_the_time_passed():
    smoother = Smoother(SmoothingConfig(method="ema", ema_tau=1.0))
    assert smoother.update(1.0, 0.0) == (1.0, 1)
    value, _ = smoother.update(0.0, 1.0)
    assert value == pytest.approx(math.exp(-1.0))
    # the same time in ten steps of 0.1 s gives the same value
    stepped = Smoother(SmoothingConfig(method="ema", ema_tau=1.0))
    stepped.update(1.0, 0.0)
    for step in range(1, 11):
        value_10, _ = stepped.update(0.0, step / 10)
    assert value_10 == pytest.approx(math.exp(-1.0))


def test_a_frame_without_evidence_neither_breaks_nor_extends_a_run():
    rule = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_frames=3)
    smoother = Smoother(rule)
    steps = [(0.9, True), (0.9, True), (0.9, True), (0.0, False), (0.0, False), (0.0, False), (0.0, False)]
    # on after three frames above `on`; four frames with no object (probability 0 by the rule) keep it on
    assert [smoother.update(p, None, evidence)[1] for p, evidence in steps] == [0, 0, 1, 1, 1, 1, 1]
    ema = Smoother(SmoothingConfig(method="ema", ema_alpha=0.5))
    assert ema.update(0.0, None, False) == (None, 0)  # no evidence yet: nothing to hold
    assert ema.update(0.8, None, True) == (0.8, 1)
    assert ema.update(0.0, None, False) == (0.8, 1)
    # without smoothing a frame is decided alone: the paper's rule makes it 0
    assert Smoother(SmoothingConfig()).update(0.0, None, False) == (None, 0)


def test_an_object_gone_longer_than_a_detectors_miss_is_evidence_again():
    rule = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_frames=1, missing_s=1.0)
    smoother = Smoother(rule)
    times = [i / 3 for i in range(6)]
    steps = [(0.9, True)] + [(0.0, False)] * 5
    # no object from 1/3 s: missing evidence for 1 s (the frames at 1/3, 2/3 and 1 s cover it, each its own third
    # of a second), then its probability (0) counts and turns the decision off
    assert [smoother.update(p, t, e)[1] for (p, e), t in zip(steps, times, strict=True)] == [1, 1, 1, 0, 0, 0]
    # missing_s 0: every frame without an object counts at once
    at_once = Smoother(rule.model_copy(update={"missing_s": 0.0}))
    assert [at_once.update(p, t, e)[1] for (p, e), t in zip(steps, times, strict=True)] == [1, 0, 0, 0, 0, 0]


def test_a_rule_in_words():
    assert describe(SmoothingConfig()) == "per frame"
    assert describe(SmoothingConfig(method="ema", ema_tau=2.0)) == "ema tau 2 s"
    assert describe(SmoothingConfig(method="hysteresis", on=0.7, off=0.3, min_duration=0.5)) == (
        "hysteresis 0.7/0.3 for 0.5 s"
    )
    assert describe(SmoothingConfig(method="hysteresis")) == "hysteresis 0.6/0.4 for 3 frames"


KWAN2020 = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "kwan2020" / "post_processing.json"


def decided(frames: list, probability: dict, fps: float) -> list[tuple[float, int, int]]:
    """The 3-fps frames sampled at `fps` (each frame repeated, or every third kept at 1 fps), windowed over 1 s and
    decided by the full-data default rule as predict decides: (time, decision, label) per frame."""
    count = int(len(frames) / 3.0 * fps - 1e-9) + 1
    sources = [frames[min(len(frames) - 1, int(k * 3.0 / fps + 1e-9))] for k in range(count)]
    copies = [src.model_copy(update={"frame": k, "time_s": round(k / fps, 6)}) for k, src in enumerate(sources)]
    link_videos(copies)
    given = {id(copy): probability[src.key] for copy, src in zip(copies, sources, strict=True)}
    means = window_means(copies, "1s", given, no_object_rule=True)
    smoother = Smoother(SmoothingConfig(method="hysteresis", on=0.8, off=0.3, min_duration=0.5), ramps=True)
    return [
        (
            c.time_s,
            smoother.update(float(m), c.time_s, is_evidence(c, True), evidence_weight(c, "1s", True))[1],
            c.label,
        )
        for c, m in zip(copies, means, strict=True)
    ]


def edges(trace: list[tuple[float, int, int]]) -> list[tuple[int, float]]:
    return [(d, t) for (t, d, _), (_, before, _) in zip(trace, [(0, 0, 0), *trace], strict=False) if d != before]


def onsets(trace: list[tuple[float, int, int]]) -> list[float | None]:
    """Per offer (a run of label 1), the time from its first frame to the first decision on from there."""
    starts = [i for i, (_, _, y) in enumerate(trace) if y == 1 and (i == 0 or trace[i - 1][2] != 1)]
    return [next((t - trace[i][0] for t, d, _ in trace[i:] if d), None) for i in starts]


@pytest.mark.slow
@pytest.mark.skipif(not KWAN2020.exists(), reason=f"kwan2020 is not at {KWAN2020}")
def test_kwan2020_streams_decide_alike_at_3_10_and_30_fps_and_onsets_hold_at_1_fps():
    _, records, _ = usable_frames(KWAN2020, QUIET)
    videos = sorted({r.video_name for r in records}, key=lambda name: int(name.split("_")[1]))
    config = make_config(window=1, smoothing=None)
    probability = {}
    for half in (videos[0::2], videos[1::2]):  # out-of-fold probabilities: fitted on the other half's videos
        model = BARE_FITS["hgb"]([r for r in records if r.video_name not in half], config, KWAN2020.parent, QUIET)
        rows = [r for r in records if r.video_name in half]
        probability.update(zip((r.key for r in rows), map(float, model.predict_proba(rows)), strict=True))
    by_video = {name: sorted((r for r in records if r.video_name == name), key=lambda r: r.frame) for name in videos}
    pairs = [(f"video_{14 + i}_ml.json", f"video_{1 + i}_ml.json") for i in range(12)] + [("video_13_ml.json",)]
    same, close, matched, on_time = dict.fromkeys((10.0, 30.0), 0), 0, 0, []
    for index, names in enumerate(pairs):
        # a name of its own: the probabilities are keyed by record key, which holds the stream's name
        stream = splice([by_video[name] for name in names], f"stream{index}")
        sources = [r for name in names for r in by_video[name]]
        probability.update((r.key, probability[src.key]) for r, src in zip(stream, sources, strict=True))
        base = decided(stream, probability, 3.0)
        for fps in same:
            found = edges(decided(stream, probability, fps))
            if [d for d, _ in found] == [d for d, _ in edges(base)]:
                same[fps] += 1
                matched += len(found)
                close += sum(abs(a - b) < 1 / 3 for (_, a), (_, b) in zip(found, edges(base), strict=True))
        dropped = onsets(decided(stream, probability, 1.0))
        on_time += [
            a is not None and b is not None and abs(a - b) <= 1.0 for a, b in zip(onsets(base), dropped, strict=True)
        ]
    # measured: the same events on 13 of 13 streams at 10 and at 30 fps, 159 of their 160 events within one original
    # frame (the other a 10-fps copy's 0.3/0.4-s spans), 11 of 13 onsets within 1 s at 1 fps (short of 9 in 10)
    assert same == {10.0: 13, 30.0: 13} and close >= matched - 1
    assert sum(on_time) >= 11 and len(on_time) == 13
