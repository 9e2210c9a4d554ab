"""Hostile values (issue 10, items 3, 4, 6, 8): non-finite numbers in stores, checkpoints that disagree with
themselves, and numeric options out of range are each one line, before anything is written or loaded."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import Cli
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.console import QUIET
from handover_cli.dev.synthetic import legacy_items, synthetic_store, write_store
from handover_cli.errors import InputError, OutputError, SchemaError
from handover_cli.io.store import atomic_write_json
from handover_cli.learning.features import feature_matrix
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.mlp import fit_mlp
from handover_cli.learning.option_values import make_config
from handover_cli.schemas import TrainConfig, load_feature_store
from handover_cli.stages import predict as predict_stage
from handover_cli.stages import train as train_stage

NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
DETECTIONS = ("object_detection", "keypoint_detection", "head_pose_estimation")


@pytest.fixture(scope="module")
def store_data() -> dict:
    return synthetic_store(1, 6, seed=0).model_dump(mode="json")


def _float_paths(value, path: tuple = ()) -> list[tuple]:
    """The path of every float leaf (the store's numbers: boxes, scores, keypoints, angles, times)."""
    if isinstance(value, dict):
        return [p for key, item in value.items() for p in _float_paths(item, (*path, key))]
    if isinstance(value, list):
        return [p for index, item in enumerate(value) for p in _float_paths(item, (*path, index))]
    return [path] if isinstance(value, float) else []


def _set(data, path: tuple, value) -> None:
    for step in path[:-1]:
        data = data[step]
    data[path[-1]] = value


def _loads_with(data: dict, path: tuple, value: float) -> str:
    changed = json.loads(json.dumps(data))
    _set(changed, path, value)
    with tempfile.TemporaryDirectory() as folder:
        feats = Path(folder) / "feats.json"
        feats.write_text(json.dumps(changed))  # json writes NaN / Infinity literals, as a hostile file would
        with pytest.raises(SchemaError) as caught:
            load_feature_store(feats)
        return str(caught.value).replace(str(feats), "FEATS")


# --- item 3: NaN and infinities ------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.data(), NON_FINITE)
def test_any_non_finite_store_number_is_refused_naming_the_frame_and_field(store_data, data, value):
    paths = [("frames", *path) for i, frame in enumerate(store_data["frames"]) for path in _float_paths(frame, (i,))]
    path = data.draw(st.sampled_from(paths))
    record = store_data["frames"][path[1]]
    where = ".".join(map(str, path))
    assert _loads_with(store_data, path, value) == (
        f"FEATS: frame {record['video_name']}/{record['frame']}: field '{where}': Input should be a finite number"
    )


@settings(max_examples=30, deadline=None)
@given(st.data(), NON_FINITE)
def test_any_non_finite_number_of_a_legacy_file_is_refused_naming_the_frame(data, value):
    items = legacy_items(synthetic_store(1, 6, seed=0))
    paths = [
        (i, *p) for i, item in enumerate(items) for field in DETECTIONS for p in _float_paths(item[field], (field,))
    ]
    path = data.draw(st.sampled_from(paths))
    _set(items, path, value)
    with tempfile.TemporaryDirectory() as folder:
        legacy = Path(folder) / "legacy.json"
        legacy.write_text(json.dumps(items))
        with pytest.raises(SchemaError) as caught:
            load_feature_store(legacy)
    item = items[path[0]]
    message = str(caught.value)
    # The legacy layout is normalised first, so the field is the normalised one; a face box's x or y is in two
    # corners (x, x + w), so it counts twice.
    assert message.startswith(f"{legacy}: frame {item['video_name']}/{item['frame']}: field 'frames.{path[0]}.")
    assert message.split("': ", 1)[1] in (
        "Input should be a finite number",
        "Input should be a finite number (+1 more)",
    )


def test_train_on_a_store_with_one_nan_keypoint_is_one_line_and_writes_no_model(tmp_path, store_data):
    changed = json.loads(json.dumps(store_data))
    changed["frames"][2]["keypoint_detection"]["pred_keypoints"][0][9][0] = math.nan
    feats = tmp_path / "feats.json"
    feats.write_text(json.dumps(changed))
    result = Cli()("train", feats, "-o", tmp_path / "run", "--epochs", "2")
    assert result.exit_code == 1
    key = f"{changed['frames'][2]['video_name']}/{changed['frames'][2]['frame']}"
    assert result.stderr == (
        f"error: {feats}: frame {key}: field 'frames.2.keypoint_detection.pred_keypoints.0.9.0': "
        "Input should be a finite number\n"
    )
    assert not (tmp_path / "run" / "model.pt").exists()


def test_a_training_run_that_fails_after_the_fit_leaves_no_model(tmp_path, monkeypatch):
    feats = write_store(synthetic_store(2, 10, seed=0), tmp_path / "feats.json")

    def failing_score(predictor, records):
        raise InputError("scoring failed")

    monkeypatch.setattr(train_stage, "score", failing_score)
    with pytest.raises(InputError, match="^scoring failed$"):
        train_stage.train(feats, tmp_path / "run", make_config(epochs=2, hidden=[8], method="mlp"), QUIET)
    assert list((tmp_path / "run").iterdir()) == []


def test_a_diverging_fit_is_one_line_not_a_nan_model():
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(representation="relative", epochs=50, hidden=[8], lr=1e30, standardize=False, method="mlp")
    with pytest.raises(InputError) as caught:
        fit_mlp(records, config, Path("."), QUIET)
    assert str(caught.value) == "training diverged at epoch 2 (the loss is not finite); lower --lr"


def test_finite_numbers_too_large_for_the_features_never_reach_a_fit():
    store = synthetic_store(1, 6, seed=0)
    record = next(record for record in store.frames if record.ok and record.keypoint_detection.selected is not None)
    record.keypoint_detection.pred_keypoints[record.keypoint_detection.selected][5][0] = 1e300
    with pytest.raises(InputError) as caught:
        feature_matrix(store.frames, "relative")
    assert str(caught.value) == (
        f"frame {record.key}: feature left_shoulder_dx is not finite; its detections hold numbers too large to "
        "compute with, re-run `handover extract` on it"
    )


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_json_artifacts_never_hold_non_finite_numbers(tmp_path, value):
    path = tmp_path / "metrics.json"
    with pytest.raises(OutputError) as caught:
        atomic_write_json(path, {"f1": value})
    assert str(caught.value) == (
        f"{path}: not written: a value is NaN or infinite, which JSON cannot hold; please report this bug"
    )
    assert list(tmp_path.iterdir()) == []


# --- item 4: checkpoints that disagree with themselves --------------------------------------------


@pytest.fixture(scope="module")
def checkpoint() -> dict:
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(representation="relative", epochs=2, hidden=[8], method="mlp")
    return fit_mlp(records, config, Path("."), QUIET).checkpoint()


def _set_absolute(checkpoint: dict) -> None:
    checkpoint["representation"] = checkpoint["config"]["representation"] = "absolute"


def _set_absolute_names(checkpoint: dict) -> None:
    from handover_cli.learning.features import REPRESENTATIONS

    _set_absolute(checkpoint)
    checkpoint["feature_names"] = list(REPRESENTATIONS["absolute"].names)


@pytest.mark.parametrize(
    "change,problem",
    [
        (
            lambda c: c["config"].update(representation="absolute"),
            "field '<top level>': Value error, representation 'relative' disagrees with config.representation "
            "'absolute'",
        ),
        (
            lambda c: c.update(threshold=0.3),
            "field '<top level>': Value error, threshold 0.3 disagrees with config.threshold 0.5",
        ),
        (lambda c: c.update(threshold=math.nan), "field 'threshold': Input should be a finite number"),
        (lambda c: c.update(threshold=1.5), "field 'threshold': Input should be less than or equal to 1"),
        (
            lambda c: (c.update(threshold=-0.1), c["config"].update(threshold=-0.1)),
            # config.threshold is refused too, since TrainConfig bounds it
            "field 'threshold': Input should be greater than or equal to 0 (+1 more)",
        ),
        (
            _set_absolute,
            "ValueError: feature_names are not the 29 features of representation 'absolute'",
        ),
        (
            _set_absolute_names,
            "ValueError: normalisation mean and std must hold 29 values, one per feature",
        ),
        (
            lambda c: c["model_args"].update(n_inputs=99),
            "ValueError: model_args.n_inputs is 99 but representation 'relative' gives {inputs} inputs",
        ),
        (
            lambda c: c["state_dict"]["layers.0.weight"].__setitem__((0, 0), math.nan),
            "ValueError: checkpoint.state_dict.layers.0.weight holds NaN or infinite values",
        ),
        (
            lambda c: c["normalisation"]["std"].__setitem__(0, math.inf),
            "ValueError: checkpoint.normalisation.std holds NaN or infinite values",
        ),
    ],
)
def test_a_checkpoint_that_disagrees_with_itself_is_the_damaged_line(tmp_path, checkpoint, change, problem):
    changed = {
        **checkpoint,
        "config": dict(checkpoint["config"]),
        "model_args": dict(checkpoint["model_args"]),
        "normalisation": {k: v.clone() if torch.is_tensor(v) else v for k, v in checkpoint["normalisation"].items()},
        "state_dict": {k: v.clone() for k, v in checkpoint["state_dict"].items()},
    }
    change(changed)
    torch.save(changed, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    inputs = checkpoint["model_args"]["n_inputs"]
    assert (
        str(caught.value)
        == f"{tmp_path / 'model.pt'}: damaged mlp checkpoint ({problem.format(inputs=inputs)}); train it again"
    )


def test_the_unchanged_checkpoint_loads(tmp_path, checkpoint):
    torch.save(checkpoint, tmp_path / "model.pt")
    assert load_predictor(tmp_path).config.threshold == 0.5


def test_image_method_checkpoints_go_through_the_same_header_check(tmp_path):
    from handover_cli.learning.image_methods import IMAGE_LOADERS

    method = next(iter(IMAGE_LOADERS))
    config = TrainConfig(method=method, threshold=0.5).model_dump()
    torch.save({"format": 1, "method": method, "threshold": math.inf, "config": config}, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged {method} checkpoint (field 'threshold': Input should be a finite number); "
        "train it again"
    )


# --- items 6 and 8: numeric options ---------------------------------------------------------------


def _one_error_line(result) -> str:
    assert result.exit_code == 1, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


outside_fps = st.one_of(
    NON_FINITE, st.floats(max_value=1e-4, exclude_max=True), st.floats(min_value=1000, exclude_min=True)
)
outside_time = st.one_of(
    NON_FINITE, st.floats(max_value=0, exclude_max=True), st.floats(min_value=1e7, exclude_min=True)
)


@settings(max_examples=40, deadline=None)
@given(outside_fps)
def test_slice_refuses_any_fps_out_of_range_in_one_line(tmp_path_factory, fps):
    line = _one_error_line(Cli()("slice", "clip.mp4", "-o", tmp_path_factory.mktemp("frames"), "--fps", repr(fps)))
    if math.isnan(fps) or fps <= 0 or math.isinf(fps):
        assert line == f"error: --fps must be a positive number (got {fps})"
    else:
        assert line == f"error: --fps must be between 0.0001 and 1000 frames per second (got {fps})"


@settings(max_examples=40, deadline=None)
@given(outside_time)
def test_slice_refuses_any_start_out_of_range_in_one_line(tmp_path_factory, start):
    line = _one_error_line(Cli()("slice", "clip.mp4", "-o", tmp_path_factory.mktemp("frames"), "--start", repr(start)))
    if math.isnan(start) or start < 0:
        assert line == f"error: --start must be at least 0 seconds (got {start})"
    else:
        assert line == f"error: --start must be at most 1e+07 seconds (got {start})"


outside_seed = st.one_of(st.integers(max_value=-1), st.integers(min_value=2**32))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["train", "eval"]), outside_seed)
def test_train_and_eval_refuse_any_seed_out_of_range_before_reading_the_store(tmp_path_factory, command, seed):
    folder = tmp_path_factory.mktemp("run")
    line = _one_error_line(Cli()(command, folder / "missing.json", "-o", folder / "out", "--seed", str(seed)))
    assert line == f"error: --seed {seed}: must be 0 to 4294967295"


outside_side = st.one_of(st.integers(max_value=31), st.integers(min_value=8193, max_value=10**30))


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["--min-size", "--max-size"]), outside_side)
def test_extract_refuses_any_detector_size_out_of_range_before_loading_models(tmp_path_factory, option, size):
    folder = tmp_path_factory.mktemp("extract")
    line = _one_error_line(Cli()("extract", folder, "-o", folder / "feats.json", option, str(size)))
    assert line == f"error: {option} {size}: must be 32 to 8192"


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["slice", "clip.mp4", "-o", "{tmp}", "--fps", "1e308"],
            "--fps must be between 0.0001 and 1000 frames per second (got 1e+308)",
        ),
        (
            ["slice", "clip.mp4", "-o", "{tmp}", "--fps", "1e-308"],
            "--fps must be between 0.0001 and 1000 frames per second (got 1e-308)",
        ),
        (["slice", "clip.mp4", "-o", "{tmp}", "--start", "inf"], "--start must be at most 1e+07 seconds (got inf)"),
        (["slice", "clip.mp4", "-o", "{tmp}", "--end", "inf"], "--end must be at most 1e+07 seconds (got inf)"),
        (["slice", "clip.mp4", "-o", "{tmp}", "--every", "10000001"], "--every must be at most 1000000 (got 10000001)"),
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
        (["predict", "{tmp}", "-m", "{tmp}", "--start", "1e300"], "--start must be at most 1e+07 seconds (got 1e+300)"),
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
            "--test-fraction nan: must be between 0 and 1",
        ),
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
    assert _one_error_line(result) == f"error: {message}"


class _NanPredictor:
    config = TrainConfig()

    def predict_proba(self, records):
        return np.full(len(records), np.nan, dtype=np.float32)


def test_predict_never_writes_a_nan_probability(tmp_path, monkeypatch):
    feats = write_store(synthetic_store(1, 6, seed=0), tmp_path / "feats.json")
    monkeypatch.setattr(predict_stage, "load_model", lambda run_dir: _NanPredictor())
    out = tmp_path / "predictions.jsonl"
    with pytest.raises(InputError) as caught:
        predict_stage.predict([feats], predict_stage.PredictConfig(model=tmp_path, output=out))
    first = next(record for record in load_feature_store(feats).frames if record.ok)
    assert str(caught.value) == f"frame {first.key}: the model's probability is not finite; train the model again"
    assert not out.exists()
