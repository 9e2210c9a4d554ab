"""The one translation of a config's validation error: the field, the value and the problem worded from the
field's declared bounds (the library's line), and the flag in the field's place on the command line."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from helpers import DIGITS, NON_FINITE, Cli, one_error_line
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.config import (
    EvalConfig,
    EvalOptions,
    FinetuneConfig,
    LiveOptions,
    SmoothingConfig,
    TrainConfig,
    build,
)
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import ConfigError
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE
from handover_cli.schemas import RunConfig
from handover_cli.stages import evaluate as evaluate_stage


@pytest.mark.parametrize(
    "model,values,field,value,problem",
    [
        (TrainConfig, {"batch_size": 0}, "batch_size", 0, "must be 1 to 1000000"),
        (TrainConfig, {"batch_size": 2_000_000}, "batch_size", 2_000_000, "must be 1 to 1000000"),
        (TrainConfig, {"val_fraction": 1.0}, "val_fraction", 1.0, "must be in [0, 1)"),
        (TrainConfig, {"threshold": 0.0}, "threshold", 0.0, "must be in (0, 1)"),
        (TrainConfig, {"weight_decay": -1.0}, "weight_decay", -1.0, "must be in [0, 1000]"),
        (TrainConfig, {"patience": -1}, "patience", -1, "must not be negative"),
        (TrainConfig, {"lr": float("nan")}, "lr", float("nan"), "must be a finite number"),
        (TrainConfig, {"hidden": [8, 0]}, "hidden", [8, 0], "layer sizes must be positive"),
        (
            TrainConfig,
            {"without": ["colour"]},
            "without",
            "colour",
            "must be 'object', 'keypoints', 'head-pose' or 'confidences'",
        ),  # fmt: skip
        (LiveOptions, {"stall_timeout": 0.0}, "stall_timeout", 0.0, "must be in (0, 86400]"),
        (SmoothingConfig, {"min_frames": 0}, "min_frames", 0, "must be 1 to 1000"),
        (SmoothingConfig, {"min_frames": 10**23}, "min_frames", 10**23, "must be 1 to 1000"),
        (
            SmoothingConfig,
            {"ema_tau": 5e-324},
            "ema_tau",
            5e-324,
            "must be at least 0.001 seconds: times are kept to the millisecond",
        ),
        (
            SmoothingConfig,
            {"min_duration": 1e-300},
            "min_duration",
            1e-300,
            "must be 0 or at least 0.001 seconds: times are kept to the millisecond",
        ),
        (
            SmoothingConfig,
            {"missing_s": 0.0005},
            "missing_s",
            0.0005,
            "must be 0 or at least 0.001 seconds: times are kept to the millisecond",
        ),
    ],
)
def test_a_config_error_carries_the_field_value_and_problem(model, values, field, value, problem):
    with pytest.raises(ConfigError) as caught:
        build(model, **values)
    err = caught.value
    assert (err.field, err.problem) == (field, problem)
    assert repr(err.value) == repr(value)
    assert str(err) == f"{field} {value!r}: {problem}"


def test_a_cross_field_check_names_the_later_field():
    with pytest.raises(ConfigError) as caught:
        build(FinetuneConfig, coco="c.json", images="i", categories=["apple"], min_size=900, max_size=800)
    assert str(caught.value) == "max_size 800: must not be below the shorter side (900)"


@pytest.mark.parametrize(
    "args,line",
    [
        (["train", "{tmp}/f.json", "-o", "{tmp}", "--batch-size", "0"], "--batch-size 0: must be 1 to 1000000"),
        (["train", "{tmp}/f.json", "-o", "{tmp}", "--val-fraction", "1"], "--val-fraction 1: must be in [0, 1)"),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "median"],
            "--smoothing 'median': must be 'none', 'ema' or 'hysteresis'",
        ),  # fmt: skip
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--camera", "0", "--preview", "70000"],
            "--preview 70000: must be 0 to 65535",
        ),  # fmt: skip
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "hysteresis", "--min-frames", "0"],
            "--min-frames 0: must be 1 to 1000",
        ),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "hysteresis", "--min-frames", "99999999999999999999999"],
            "--min-frames 99999999999999999999999: must be 1 to 1000",
        ),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "ema", "--ema-tau", "1e-300"],
            "--ema-tau 1e-300: must be at least 0.001 seconds: times are kept to the millisecond",
        ),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "hysteresis", "--min-duration", "-1"],
            "--min-duration -1: must be in [0, 600]",
        ),
        (["train", "{tmp}", "-o", "{tmp}", "--on", "0.7"], "--on: shapes a rule; give --smoothing ema or hysteresis"),
        (
            [
                "finetune-detector",
                "--coco",
                "{tmp}/c.json",
                "--images",
                "{tmp}",
                "--category",
                "apple",
                "-o",
                "{tmp}",
                "--min-size",
                "900",
                "--max-size",
                "800",
            ],
            "--max-size 800: must not be below the shorter side (900)",
        ),  # fmt: skip
    ],
)
def test_the_command_line_names_the_flag_in_the_fields_place(cli, tmp_path, args, line):
    result = cli(*(arg.format(tmp=tmp_path) for arg in args))
    assert (result.exit_code, result.stderr) == (1, f"error: {line}\n")


# --- the models hold the command line's defaults ---------------------------------------------------------------


class _Stop(Exception):
    """Raised by a stand-in stage once it has what the command built."""


def _capture(monkeypatch, target: str, name: str, seen: dict) -> None:
    def stand_in(*args, **kwargs):
        seen.update(kwargs, args=args)
        raise _Stop

    monkeypatch.setattr(target, stand_in)
    seen.setdefault("name", name)


def test_train_with_no_options_fits_the_default_train_config(monkeypatch, tmp_path):
    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.train.train", "train", seen)
    with pytest.raises(_Stop):
        Cli()("train", tmp_path / "feats.json", "-o", tmp_path / "run")
    assert seen["args"][2] == TrainConfig()
    assert seen["frame_rate"] == DEFAULT_FRAME_RATE


def test_a_train_config_knows_the_fields_it_was_given_from_the_defaults_they_brought():
    mlp = TrainConfig(method="mlp")
    assert (mlp.window, mlp.smoothing, mlp.model_fields_set) == (1, None, {"method"})
    paper = TrainConfig.model_validate({"preset": "paper", "representation": "absolute"})
    assert (paper.method, paper.epochs, paper.model_fields_set) == ("mlp", 100, {"preset", "representation"})
    assert TrainConfig().model_fields_set == set()
    assert TrainConfig.stored(TrainConfig(seed=3).model_dump()) == TrainConfig(seed=3)


def test_eval_with_no_options_fits_the_default_train_config(monkeypatch, tmp_path):
    built: list = []
    real = evaluate_stage.given_config
    monkeypatch.setattr(evaluate_stage, "given_config", lambda given: built.append(real(given)) or built[-1])
    monkeypatch.setattr(evaluate_stage, "usable_frames", lambda *a, **k: (_ for _ in ()).throw(_Stop()))
    with pytest.raises(_Stop):
        Cli()("eval", tmp_path / "feats.json", "-o", tmp_path / "run")
    assert built == [TrainConfig()]


def test_eval_with_no_options_runs_the_default_protocol(monkeypatch, tmp_path):
    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.evaluate.evaluate", "eval", seen)
    with pytest.raises(_Stop):
        Cli()("eval", tmp_path / "feats.json", "-o", tmp_path / "run")
    protocol, options = EvalConfig(), seen["args"][2]
    # the command passes --splits as typed ("5"); the stage parses it
    assert (options.splits, options.split_by, options.test_fraction, options.jobs) == (
        str(protocol.splits),
        protocol.split_by,
        protocol.test_fraction,
        protocol.jobs,
    )
    stage = EvalOptions()  # called from Python, the stage's options have the same defaults
    assert (stage.splits, stage.split_by, stage.test_fraction, stage.jobs) == (
        protocol.splits,
        protocol.split_by,
        protocol.test_fraction,
        protocol.jobs,
    )
    assert options.frame_rate == stage.frame_rate == DEFAULT_FRAME_RATE


def test_finetune_with_no_options_uses_the_default_finetune_config(monkeypatch, tmp_path):
    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.finetune_detector.finetune_detector", "finetune", seen)
    required = {"coco": str(tmp_path / "c.json"), "images": str(tmp_path / "im"), "categories": ["apple"]}
    with pytest.raises(_Stop):
        Cli()(
            "finetune-detector", "--coco", required["coco"], "--images", required["images"], "--categories", "apple",
            "-o", tmp_path / "run",
        )  # fmt: skip
    assert seen["args"][0] == FinetuneConfig(**required)


def test_the_paper_preset_is_the_same_rule_from_python_and_the_command_line(monkeypatch, tmp_path):
    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.train.train", "train", seen)
    with pytest.raises(_Stop):
        Cli()("train", tmp_path / "feats.json", "-o", tmp_path / "run", "--preset", "paper", "-r", "absolute")
    assert seen["args"][2] == TrainConfig(preset="paper", representation="absolute")
    assert (seen["args"][2].method, seen["args"][2].epochs, seen["args"][2].window) == ("mlp", 100, 1)


def test_predict_and_extract_with_no_options_use_the_default_extract_config(monkeypatch, tmp_path):
    from handover_cli.config import PredictConfig
    from handover_cli.stages.extract import ExtractConfig

    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.predict.predict", "predict", seen)
    with pytest.raises(_Stop):
        Cli()("predict", tmp_path / "a.jpg", "-m", tmp_path / "run")
    config = seen["args"][1]
    # no perception option: the stage takes the model's training store's, then the profile's (`perception_config`)
    assert config == PredictConfig(model=tmp_path / "run")
    extracted: dict = {}
    _capture(monkeypatch, "handover_cli.stages.extract.extract", "extract", extracted)
    with pytest.raises(_Stop):
        Cli()("extract", tmp_path / "frames", "-o", tmp_path / "feats.json")
    assert extracted["args"][2] == ExtractConfig()


def test_live_with_no_options_uses_the_default_live_options(monkeypatch, tmp_path):
    seen: dict = {}
    _capture(monkeypatch, "handover_cli.stages.live.pipeline.live_predict", "live", seen)
    with pytest.raises(_Stop):
        Cli()("predict", "--camera", "0", "-m", tmp_path / "run")
    assert seen["args"][2] == LiveOptions(camera=0)


def test_the_rule_flags_show_the_smoothing_configs_defaults():
    import inspect

    from handover_cli.cli.learning import predict_cmd, train_cmd

    for command in (train_cmd, predict_cmd):
        parameters = inspect.signature(command).parameters
        for name in ("ema_alpha", "ema_tau", "on", "off", "min_frames", "min_duration"):
            assert parameters[name].default == SmoothingConfig.model_fields[name].default, (command, name)


def test_an_artifact_from_before_decisions_decides_per_frame():
    old = TrainConfig().model_dump()
    del old["window"], old["smoothing"]
    assert (TrainConfig.stored(old).window, TrainConfig.stored(old).smoothing) == (1, None)
    # a config given afresh takes the rule's defaults for what it leaves out
    assert (TrainConfig.model_validate(old).window, TrainConfig.model_validate(old).smoothing) == ("auto", "auto")


def test_live_options_read_the_preview_port_by_its_old_name():
    assert LiveOptions(preview_port=8080) == LiveOptions(preview=8080)
    assert LiveOptions.model_validate({"preview_port": 0}).preview == 0


# --- a rule takes its own options only ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options,line",
    [
        (["--smoothing", "hysteresis", "--ema-tau", "1"], "--ema-tau 1: applies to --smoothing ema, not hysteresis"),
        (
            ["--smoothing", "ema", "--min-duration", "1"],
            "--min-duration 1: applies to --smoothing hysteresis, not ema",
        ),
        (["--smoothing", "none", "--ema-tau", "1"], "--ema-tau 1: applies to --smoothing ema, not none"),
        (
            ["--smoothing", "ema", "--ema-alpha", "0.3", "--ema-tau", "1"],
            "--ema-alpha 0.3: replaced by --ema-tau; give one of the two",
        ),
        (
            ["--smoothing", "hysteresis", "--min-frames", "5", "--min-duration", "1"],
            "--min-frames 5: replaced by --min-duration; give one of the two",
        ),
        # without --smoothing, or with auto (train chooses among its own candidates), a rule's option is refused
        (
            ["--min-frames", "5", "--min-duration", "1"],
            "--min-frames: shapes a rule; give --smoothing ema or hysteresis",
        ),
        (["--smoothing", "auto", "--ema-tau", "1"], "--ema-tau: shapes a rule; give --smoothing ema or hysteresis"),
    ],
)
def test_train_refuses_an_option_its_rule_would_drop(cli, tmp_path, options, line):
    result = cli("train", tmp_path / "f.json", "-o", tmp_path / "run", *options)
    assert (result.exit_code, result.stderr) == (1, f"error: {line}\n")


@pytest.mark.parametrize(
    "command,options,line",
    [
        (
            ["predict", "{tmp}/f.json", "-m", "{tmp}/run"],
            ["--smoothing", "hysteresis", "--ema-tau", "1"],
            "--ema-tau 1: applies to --smoothing ema, not hysteresis",
        ),
        (
            ["predict", "{tmp}/f.json", "-m", "{tmp}/run", "--camera", "0"],
            ["--smoothing", "none", "--on", "0.7"],
            "--on 0.7: applies to --smoothing hysteresis, not none",
        ),
        (
            ["eval", "{tmp}/f.json", "-o", "{tmp}/run"],
            ["--smoothing", "ema", "--ema-alpha", "0.3", "--ema-tau", "1"],
            "--ema-alpha 0.3: replaced by --ema-tau; give one of the two",
        ),
    ],
)
def test_predict_live_and_eval_refuse_an_option_their_rule_would_drop(cli, tmp_path, command, options, line):
    result = cli(*(arg.format(tmp=tmp_path) for arg in command), *options)
    assert (result.exit_code, result.stderr) == (1, f"error: {line}\n")


def test_a_rule_from_python_takes_its_own_options_only():
    with pytest.raises(ConfigError) as caught:
        build(SmoothingConfig, method="hysteresis", on=0.7, ema_alpha=0.3)
    assert str(caught.value) == "ema_alpha 0.3: applies to --smoothing ema, not hysteresis"
    # an option at its default changes nothing, so a rule's own dump (every field) reads back as the rule
    assert SmoothingConfig(method="hysteresis", ema_alpha=0.5, min_frames=3, min_duration=1.0).min_duration == 1.0


@given(
    st.sampled_from(["none", "ema", "hysteresis"]),
    st.floats(0.01, 1.0),
    st.none() | st.floats(0.01, 600.0),
    st.integers(1, 50),
    st.none() | st.just(0.0) | st.floats(0.001, 600.0),  # a hold is 0 or at least 1 ms
)
def test_every_rule_reads_back_from_its_dump(method, alpha, tau, frames, duration):
    ema = {"ema_alpha": alpha} if tau is None else {"ema_tau": tau}
    hysteresis = {"min_frames": frames} if duration is None else {"min_duration": duration}
    rule = SmoothingConfig(method=method, **{"ema": ema, "hysteresis": hysteresis, "none": {}}[method])
    assert SmoothingConfig.model_validate(rule.model_dump()) == rule
    assert SmoothingConfig.model_validate_json(rule.model_dump_json()) == rule


def test_a_stored_rule_with_options_it_ignored_still_loads_as_it_decided():
    # written before a rule took its own options only: the options it ignored then are dropped on load
    stored = TrainConfig(method="logreg", smoothing=SmoothingConfig(method="hysteresis", min_duration=1.0)).model_dump()
    stored["smoothing"].update(ema_tau=1.0, ema_alpha=0.3, min_frames=5)
    run = RunConfig.model_validate({"train": stored})
    assert run.train.smoothing == SmoothingConfig(method="hysteresis", min_duration=1.0)
    assert TrainConfig.stored(stored).smoothing == run.train.smoothing


# --- every numeric option is bounded up front, in one line ------------------------------------------------------------


outside_fps = st.one_of(
    NON_FINITE, st.floats(max_value=1e-4, exclude_max=True), st.floats(min_value=1000, exclude_min=True)
)


outside_time = st.one_of(
    NON_FINITE, st.floats(max_value=0, exclude_max=True), st.floats(min_value=1e7, exclude_min=True)
)


@settings(max_examples=40, deadline=None)
@given(outside_fps)
def test_slice_refuses_any_fps_out_of_range_in_one_line(tmp_path_factory, fps):
    line = one_error_line(Cli()("slice", "clip.mp4", "-o", tmp_path_factory.mktemp("frames"), "--fps", repr(fps)))
    if math.isnan(fps) or fps <= 0 or math.isinf(fps):
        assert line == f"error: --fps {fps!r}: must be a positive number"
    else:
        assert line == f"error: --fps {fps!r}: must be between 0.0001 and 1000 frames per second"


@settings(max_examples=40, deadline=None)
@given(outside_time)
def test_slice_refuses_any_start_out_of_range_in_one_line(tmp_path_factory, start):
    line = one_error_line(Cli()("slice", "clip.mp4", "-o", tmp_path_factory.mktemp("frames"), "--start", repr(start)))
    if math.isnan(start) or start < 0:
        assert line == f"error: --start {start!r}: must be at least 0 seconds"
    else:
        assert line == f"error: --start {start!r}: must be at most 1e+07 seconds"


outside_seed = st.one_of(st.integers(max_value=-1), st.integers(min_value=2**32))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["train", "eval"]), outside_seed)
def test_train_and_eval_refuse_any_seed_out_of_range_before_reading_the_store(tmp_path_factory, command, seed):
    folder = tmp_path_factory.mktemp("run")
    line = one_error_line(Cli()(command, folder / "missing.json", "-o", folder / "out", "--seed", str(seed)))
    assert line == f"error: --seed {seed}: must be 0 to 4294967295"


outside_side = st.one_of(st.integers(max_value=31), st.integers(min_value=8193, max_value=10**30))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["--min-size", "--max-size"]), outside_side)
def test_extract_refuses_any_detector_size_out_of_range_before_loading_models(tmp_path_factory, option, size):
    folder = tmp_path_factory.mktemp("extract")
    line = one_error_line(Cli()("extract", folder, "-o", folder / "feats.json", option, str(size)))
    assert line == f"error: {option} {size}: must be 32 to 8192"


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["slice", "clip.mp4", "-o", "{tmp}", "--fps", "1e308"],
            "--fps 1e308: must be between 0.0001 and 1000 frames per second",
        ),
        (
            ["slice", "clip.mp4", "-o", "{tmp}", "--fps", "1e-308"],
            "--fps 1e-308: must be between 0.0001 and 1000 frames per second",
        ),
        (["slice", "clip.mp4", "-o", "{tmp}", "--start", "inf"], "--start inf: must be at most 1e+07 seconds"),
        (["slice", "clip.mp4", "-o", "{tmp}", "--end", "inf"], "--end inf: must be at most 1e+07 seconds"),
        (["slice", "clip.mp4", "-o", "{tmp}", "--every", "10000001"], "--every 10000001: must be at most 1000000"),
        (
            ["extract", "{tmp}", "-o", "{tmp}/f.json", "--max-size", "1"],
            "--max-size 1: must be 32 to 8192",
        ),
        (
            ["extract", "{tmp}", "-o", "{tmp}/f.json", "--min-size", "100", "--max-size", "50"],
            "--min-size 100: must not exceed --max-size 50",
        ),
        (
            ["extract", "{tmp}", "-o", "{tmp}/f.json", "--fps", "inf"],
            "--fps inf: must be a finite number",
        ),
        (["predict", "{tmp}", "-m", "{tmp}", "--start", "1e300"], "--start 1e300: must be at most 1e+07 seconds"),
        (
            ["extract", "{tmp}", "-o", "{tmp}/f.json", "--batch-size", "100000"],
            "--batch-size 100000: must be 1 to 1024",
        ),
        (["train", "{tmp}/f.json", "-o", "{tmp}", "--lr", "inf"], "--lr inf: must be a finite number"),
        (["train", "{tmp}/f.json", "-o", "{tmp}", "--epochs", "10000000"], "--epochs 10000000: must be 1 to 1000000"),
        (
            ["train", "{tmp}/f.json", "-o", "{tmp}", "--hidden", "100000"],
            "--hidden 100000: layer sizes are at most 65536",
        ),
        (["eval", "{tmp}/f.json", "-o", "{tmp}", "--splits", "100000"], "--splits 100000: must be at most 1000"),
        (
            ["eval", "{tmp}/f.json", "-o", "{tmp}", "--test-fraction", "nan"],
            "--test-fraction nan: must be a finite number",
        ),
        (["eval", "{tmp}/f.json", "-o", "{tmp}", "--test-fraction", "1"], "--test-fraction 1: must be in (0, 1)"),
        (["eval", "{tmp}/f.json", "-o", "{tmp}", "--lr", "-1"], "--lr -1: must be positive"),
        (
            ["label", "{tmp}/f.json", "--serve", "--port", "70000"],
            "--port 70000: must be 0 to 65535 (0 picks a free one)",
        ),
        (
            ["render-skeleton", "{tmp}/f.json", "-o", "{tmp}", "--size", "100000"],
            "--size 100000: too large; use at most 4096 pixels",
        ),
        (
            [
                "finetune-detector",
                "--coco",
                "{tmp}/c.json",
                "--images",
                "{tmp}",
                "--category",
                "apple",
                "-o",
                "{tmp}",
                "--seed",
                "-1",
            ],
            "--seed -1: must be 0 to 4294967295",
        ),
        (
            [
                "finetune-detector",
                "--coco",
                "{tmp}/c.json",
                "--images",
                "{tmp}",
                "--category",
                "apple",
                "-o",
                "{tmp}",
                "--lr",
                "inf",
            ],
            "--lr inf: must be a finite number",
        ),
        (
            [
                "finetune-detector",
                "--coco",
                "{tmp}/c.json",
                "--images",
                "{tmp}",
                "--category",
                "apple",
                "-o",
                "{tmp}",
                "--max-size",
                "100000",
            ],
            "--max-size 100000: must be 32 to 8192",
        ),
    ],
)
def test_every_numeric_option_is_bounded_up_front_in_one_line(tmp_path, args, message):
    result = Cli()(*(arg.format(tmp=tmp_path) for arg in args))
    assert one_error_line(result) == f"error: {message}"


# --- option values no number parser takes -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic_feats(tmp_path_factory) -> Path:
    """A store for commands refused at their options (the store is never read)."""
    return write_store(synthetic_store(3, 20, seed=0), tmp_path_factory.mktemp("store") / "feats.json")


@pytest.mark.parametrize(
    "args,line",
    [
        (("train", "{feats}", "-o", "{tmp}", "--window", "²"), "--window '²': give a number of frames"),
        (("train", "{feats}", "-o", "{tmp}", "--hidden", "64,²"), "--hidden '64,²': give layer sizes"),
        (("train", "{feats}", "-o", "{tmp}", "--window", DIGITS), f"--window '{DIGITS}': give a number of frames"),
        (("train", "{feats}", "-o", "{tmp}", "--hidden", DIGITS), f"--hidden '{DIGITS}': give layer sizes"),
        (("eval", "{feats}", "-o", "{tmp}", "--splits", "²"), "--splits '²': give a number of splits, or loo"),
        (
            ("eval", "{feats}", "-o", "{tmp}", "--splits", "999999999999999"),
            "--splits 999999999999999: must be at most 1000",
        ),
        (
            ("eval", "{feats}", "-o", "{tmp}", "--splits", "-99999999999999"),
            "--splits -99999999999999: must be at least 1",
        ),
        (("train", "{feats}", "-o", "{tmp}", "--weight-decay", "1e308"), "--weight-decay 1e308: must be in [0, 1000]"),
    ],
    ids="window hidden window-5000-digits hidden-5000-digits splits splits-huge splits-negative weight-decay".split(),
)
def test_odd_option_values_are_one_line(cli, synthetic_feats, tmp_path, args, line):
    feats = synthetic_feats
    result = cli(*(arg.format(feats=feats, tmp=tmp_path / "out") for arg in args))
    assert one_error_line(result).startswith(f"error: {line}")
    assert not (tmp_path / "out").exists()
