"""The one translation of a config's validation error: the field, the value and the problem worded from the
field's declared bounds (the library's line), and the flag in the field's place on the command line."""

from __future__ import annotations

import pytest

from handover_cli.config import FinetuneConfig, LiveOptions, SmoothingConfig, TrainConfig, build
from handover_cli.errors import ConfigError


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
        (SmoothingConfig, {"min_frames": 0}, "min_frames", 0, "must be at least 1"),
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
        (["train", "{tmp}/f.json", "-o", "{tmp}", "--val-fraction", "1"], "--val-fraction 1.0: must be in [0, 1)"),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "median"],
            "--smooth 'median': must be 'none', 'ema' or 'hysteresis'",
        ),  # fmt: skip
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--camera", "0", "--preview", "70000"],
            "--preview 70000: must be 0 to 65535",
        ),  # fmt: skip
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "hysteresis", "--min-frames", "0"],
            "--min-frames 0: must be at least 1",
        ),
        (
            ["predict", "{tmp}", "-m", "{tmp}", "--smooth", "hysteresis", "--min-duration", "-1"],
            "--min-duration -1.0: must be in [0, 600]",
        ),
        (["train", "{tmp}", "-o", "{tmp}", "--on", "0.7"], "--on: shapes a rule; give --smooth ema or hysteresis"),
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
