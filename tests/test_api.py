"""The Python API (`handover_cli.api`): every function on synthetic data, taking its command's settings as the config
models the command builds (each option a parameter or a model's field), the same settings as the command when none
is given, and the command calling it."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import json
import re
import typing
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from fake_perception import fake_modules, make_frames
from helpers import app_command, write_csv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handover_cli import api
from handover_cli.cli.main import app
from handover_cli.datasets import DatasetStatus, FetchResult
from handover_cli.dev.reference import root_command, walk
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import ConfigError, InputError
from handover_cli.schemas import (
    DetectorMetrics,
    FeatureStore,
    FramesManifest,
    LabelEvent,
    LiveOnsetEvent,
    LivePredictionLine,
    Metrics,
    OnsetEvent,
    PredictionLine,
    TrainMetrics,
)
from handover_cli.stages.extract import ExtractSummary, MergeSummary

# Cheap fits: a fixed window and rule skip the choice on streams of training videos (seconds per fit).
QUICK = {"method": "logreg", "window": 1, "smoothing": api.SmoothingConfig(method="hysteresis")}
# Settings for pixels that run the fakes on this CPU as they are.
PIXELS = api.ExtractConfig(device="cpu", precision="fp32", workers=0)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    folder = tmp_path_factory.mktemp("api")
    store = write_store(synthetic_store(n_videos=4, frames_per_video=20, seed=1), folder / "feats.json")
    run = folder / "runs" / "mine"
    metrics = api.train(store, run, api.TrainConfig(**QUICK), progress=False)
    return {"folder": folder, "store": store, "run": run, "metrics": metrics}


def test_train_returns_the_metrics_it_writes(workspace):
    metrics = workspace["metrics"]
    assert isinstance(metrics, TrainMetrics)
    assert (metrics.method, metrics.representation) == ("logreg", "geometry")
    written = TrainMetrics.model_validate_json((workspace["run"] / "metrics.json").read_text())
    assert written == metrics
    assert (workspace["run"] / "model.pt").is_file()


def test_evaluate_returns_the_metrics_per_protocol(workspace, tmp_path):
    protocol = api.EvalOptions(splits=2, method=["logreg"])
    fits = api.TrainConfig(window=1, smoothing=QUICK["smoothing"])
    results = api.evaluate(workspace["store"], tmp_path / "eval", protocol, fits, progress=False)
    assert list(results) == ["frame"]
    assert isinstance(results["frame"], Metrics)
    assert {(result.representation, result.method) for result in results["frame"].results} == {("geometry", "logreg")}
    assert (tmp_path / "eval" / "splits.json").is_file()


def test_predict_returns_the_lines_of_a_store_in_order(workspace, tmp_path):
    out = tmp_path / "p.jsonl"
    config = api.PredictConfig(model=workspace["run"], output=out, events=True)
    lines = api.predict(workspace["store"], config, progress=False)
    frames = [line for line in lines if isinstance(line, PredictionLine)]
    assert len(frames) == 80
    assert all(isinstance(line, PredictionLine | OnsetEvent) for line in lines)
    assert len(out.read_text().splitlines()) == len(lines)
    again = api.PredictConfig(model=workspace["run"], events=True)
    assert api.predict([workspace["store"]], again, progress=False) == lines


def test_label_applies_and_summarises(workspace, tmp_path):
    store = write_store(synthetic_store(n_videos=2, frames_per_video=5, seed=2, labelled=False), tmp_path / "f.json")
    options = api.LabelOptions(video=["video00=1"], ranges=["video01:0-10=0"], user="me")
    outcome = api.label(store, options, progress=False)
    assert [event.key for event in outcome.events] == [f"video00/{i}" for i in range(0, 25, 5)] + [
        "video01/0",
        "video01/5",
        "video01/10",
    ]
    assert all(isinstance(event, LabelEvent) and event.user == "me" for event in outcome.events)
    csv = write_csv(tmp_path, "frame,label\nvideo01/15,1\n")
    assert len(api.label(store, api.LabelOptions(csv_path=csv), progress=False).events) == 1
    summary = api.label(store, api.LabelOptions(summary=True), progress=False).summary
    assert (summary["frames"], summary["unlabelled"]) == (10, 1)
    read = api.read_store(store, progress=False)
    assert isinstance(read, FeatureStore)
    assert [record.label for record in read.frames].count(None) == 1


def test_extract_then_predict_frames_with_fake_modules(workspace, tmp_path):
    frames = make_frames(tmp_path)
    summary = api.extract(frames, tmp_path / "new.json", PIXELS, modules=fake_modules(), progress=False)
    assert isinstance(summary, ExtractSummary)
    assert (summary.frames, summary.ok) == (5, 5)
    assert [record.key for record in api.read_store(tmp_path / "new.json", progress=False).frames] == [
        f"clip/{i}" for i in range(5)
    ]
    config = api.PredictConfig(model=workspace["run"], events=False, extract=PIXELS)
    lines = api.predict(frames, config, modules=fake_modules(), progress=False)
    assert [line.key for line in lines] == [f"clip/{i}" for i in range(5)]


def _video(path, n: int):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (80, 60))
    for index in range(n):
        writer.write(np.full((60, 80, 3), 5 * (index + 1), np.uint8))
    writer.release()
    return path


def test_live_yields_each_line_as_its_frame_is_decided(workspace, tmp_path):
    clip = _video(tmp_path / "clip.avi", 6)
    config = api.PredictConfig(model=workspace["run"], extract=PIXELS)
    lines = list(api.live(config, api.LiveOptions(source=str(clip)), modules=fake_modules(), progress=False))
    frames = [line for line in lines if isinstance(line, LivePredictionLine)]
    assert [line.frame for line in frames] == list(range(6))
    assert all(isinstance(line, LivePredictionLine | LiveOnsetEvent) for line in lines)
    assert all(line.latency_s >= 0 for line in lines)


def test_run_live_hands_each_line_to_emit_and_returns_the_summary(workspace, tmp_path):
    clip = _video(tmp_path / "clip.avi", 6)
    lines: list = []
    config = api.PredictConfig(model=workspace["run"], extract=PIXELS)
    options = api.LiveOptions(source=str(clip))
    summary = api.run_live(config, options, emit=lines.append, modules=fake_modules(), progress=False)
    frames = [line.frame for line in lines if isinstance(line, LivePredictionLine)]
    assert (summary.processed, summary.interrupted, frames) == (6, False, list(range(6)))
    assert summary.events == sum(isinstance(line, LiveOnsetEvent) for line in lines)


def test_closing_the_live_iterator_stops_the_loop(workspace, tmp_path):
    clip = _video(tmp_path / "clip.avi", 40)
    config = api.PredictConfig(model=workspace["run"], extract=PIXELS)
    lines = api.live(config, api.LiveOptions(source=str(clip)), modules=fake_modules(), progress=False)
    first = next(lines)
    lines.close()
    assert first.frame == 0


def test_slice_videos_returns_the_manifest_it_writes(tmp_path):
    clip = _video(tmp_path / "clip.avi", 6)
    manifest = api.slice_videos(clip, tmp_path / "frames", every=2, fmt="png", progress=False)
    assert isinstance(manifest, FramesManifest)
    assert [frame.index for frame in manifest.videos[0].frames] == [0, 2, 4]
    assert FramesManifest.model_validate_json((tmp_path / "frames" / "frames.json").read_text()) == manifest


def test_merge_returns_the_summary_of_the_shards_it_joins(tmp_path):
    frames = make_frames(tmp_path)
    parts = [tmp_path / f"part{k}.json" for k in (1, 2)]
    for k, part in enumerate(parts, 1):
        config = PIXELS.model_copy(update={"shard": f"{k}/2"})
        api.extract(frames, part, config, modules=fake_modules(), progress=False)
    summary = api.merge(parts, tmp_path / "all.json", progress=False)
    assert isinstance(summary, MergeSummary)
    assert [record.key for record in api.read_store(tmp_path / "all.json", progress=False).frames] == [
        f"clip/{i}" for i in range(5)
    ]


def test_render_skeleton_returns_the_images_in_store_order(workspace, tmp_path):
    written = api.render_skeleton(workspace["store"], tmp_path / "png", size=32, progress=False)
    assert written[:2] == [tmp_path / "png" / "video00" / "0.png", tmp_path / "png" / "video00" / "5.png"]
    assert len(written) == 80 and all(path.is_file() for path in written)


def _coco(tmp_path: Path) -> tuple[Path, Path]:
    """Three 64x64 images, each with one apple box."""
    from PIL import Image

    images = tmp_path / "images"
    images.mkdir()
    rows = {"images": [], "annotations": [], "categories": [{"id": 53, "name": "apple"}]}
    for index in range(3):
        pixels = np.zeros((64, 64, 3), np.uint8)
        pixels[10:30, 20:44] = (220, 30, 30)
        Image.fromarray(pixels).save(images / f"{index}.jpg")
        rows["images"].append({"id": index, "file_name": f"{index}.jpg", "width": 64, "height": 64})
        rows["annotations"].append(
            {"id": index, "image_id": index, "category_id": 53, "bbox": [20, 10, 24, 20], "area": 480, "iscrowd": 0}
        )
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(rows))
    return path, images


def test_finetune_detector_returns_the_metrics_it_writes(tmp_path):
    coco, images = _coco(tmp_path)
    tiny = {"arch": "mobilenet", "min_size": 64, "max_size": 64, "iterations": 1, "rois_per_image": 16}
    config = api.FinetuneConfig(
        coco=str(coco), images=str(images), categories=["apple"], from_scratch=True, device="cpu", **tiny
    )
    metrics = api.finetune_detector(config, tmp_path / "run", progress=False)
    assert isinstance(metrics, DetectorMetrics)
    assert (metrics.categories, metrics.iterations, metrics.arch) == (["apple"], 1, "mobilenet")
    assert DetectorMetrics.model_validate_json((tmp_path / "run" / "metrics.json").read_text()) == metrics


def test_models_list_and_fetch_return_rows_and_files(tmp_path):
    hopenet = tmp_path / "hopenet.pkl"
    rows = api.models_list(headpose_weights=hopenet, progress=False)
    assert {"fasterrcnn_resnet50_fpn_v2", "hopenet"} <= {row.name for row in rows}
    assert next(row for row in rows if row.name == "hopenet").path == str(hopenet)
    assert not any(row.present for row in rows if row.name == "hopenet")
    assert api.models_fetch(profile="realtime", progress=False) == []  # its models are inside the wheel


def test_datasets_list_and_fetch_return_the_registrys_rows(file_server, pin_kwan2020, tmp_path):
    payload = b"[]\n"
    pin_kwan2020(payload, file_server.serve("/post_processing.json", payload))
    (row,) = api.datasets_list(root=tmp_path, progress=False)
    assert isinstance(row, DatasetStatus) and (row.name, row.status) == ("kwan2020", "missing")
    path = tmp_path / "kwan2020" / "post_processing.json"
    assert api.datasets_fetch("kwan2020", root=tmp_path, progress=False) == FetchResult("kwan2020", path, "fetched")
    assert path.read_bytes() == payload
    assert [row.status for row in api.datasets_list(root=str(tmp_path), progress=False)] == ["present"]


def test_settings_are_checked_as_the_command_checks_them(workspace, tmp_path):
    with pytest.raises(InputError) as err:
        next(api.live(api.PredictConfig(model=workspace["run"]), api.LiveOptions(), progress=False))
    assert str(err.value) == "live: give camera=N (a local camera) or source=URL (a stream, or a video file)"
    with pytest.raises(InputError) as err:
        api.extract(tmp_path, tmp_path / "f.json", ray_workers=2, progress=False)
    assert str(err.value) == "--ray-workers: only with --ray; add --ray local (or auto, or the cluster's address)"
    with pytest.raises(InputError) as err:
        api.train(workspace["store"], tmp_path / "x", api.TrainConfig(method="mlp", false_alarms_per_hour=30))
    assert str(err.value).startswith("--false-alarms-per-hour 30: a budget the decision is chosen within; ")
    with pytest.raises(ConfigError) as err:
        api.evaluate(workspace["store"], tmp_path / "e", training=api.TrainConfig(method="mlp"), progress=False)
    assert str(err.value) == "method: is the protocol's: give it as EvalOptions(method=...)"
    with pytest.raises(InputError) as err:
        api.extract(tmp_path, tmp_path / "f.json", api.ExtractConfig(profile="realtime", detector_weights="d.pt"))
    assert one_error_line_of(err) == "--detector-weights: not with --profile realtime"


def one_error_line_of(err) -> str:
    """The part of an error's line before its reason in brackets."""
    return str(err.value).split(" (")[0]


def test_one_representation_or_method_named_is_a_list_of_one():
    assert (api.EvalOptions(method="logreg").method, api.EvalOptions(representation="relative").representation) == (
        ["logreg"],
        ["relative"],
    )


def test_a_config_given_brings_its_profile_for_the_fields_it_was_not_given():
    fast = api.resolved(api.ExtractConfig(profile="fast", object_score=0.5))
    assert (fast.detector, fast.object_score) == ("mobilenet", 0.5)
    assert api.resolved(fast) == fast
    assert api.resolved(None) == api.resolved(api.ExtractConfig()) == api.ExtractConfig()


def test_a_fit_given_to_eval_is_the_fields_it_was_given(cli, monkeypatch, workspace, tmp_path):
    import handover_cli.stages.evaluate as evaluate

    calls = _stopping(monkeypatch, evaluate, "evaluate")
    with pytest.raises(Stop):
        cli("eval", workspace["store"], "-o", tmp_path, "--epochs", "7", "--window", "2")
    with pytest.raises(Stop):
        api.evaluate(workspace["store"], tmp_path, training=api.TrainConfig(epochs=7, window=2))
    assert [call["overrides"] for call in calls] == [{"epochs": 7, "window": 2}] * 2


def test_a_field_given_as_none_to_eval_is_given(monkeypatch, workspace, tmp_path):
    from handover_cli.learning.methods import METHODS

    original, rules = METHODS["hgb"], []

    def spy(records, config, store_dir, reporter):
        rules.append(config.smoothing)
        return original(records, config, store_dir, reporter)

    monkeypatch.setitem(METHODS, "hgb", spy)
    protocol = api.EvalOptions(split_by="video", splits=2, jobs=1)
    api.evaluate(workspace["store"], tmp_path, protocol, api.TrainConfig(window=1, smoothing=None), progress=False)
    # smoothing None is per frame, as `eval --smoothing none` decides: no inner fit chooses a rule
    assert rules == [None, None]


# --- the command line's names and defaults ------------------------------------------------------------------

# The API's arguments no command has: progress (the CLI's --quiet), perception modules (fakes), where live's lines
# go (emit), predict's returned lines (collect), the label server's announcer, the config models themselves, and the
# config fields the command line leaves at their defaults or names otherwise (extra: --image-option and
# --no-pretrained; the rule's `method`: --smoothing; `missing_s`, how long an unseen object keeps a rule's
# state); per command, the config fields its command does not offer (eval
# sets val_split_by by protocol, and reads one store, so no kept clips to weigh; predict's perception is
# ExtractConfig, whose shard only extract offers; finetune-detector leaves SGD's momentum, weight decay and warm-up at
# the paper's). The options only the command line has: `--json`, how the listing commands print the rows their
# function returns; train's and eval's --image-option and --no-pretrained (`TrainConfig.extra`), eval's
# (EvalOptions') preset.
API_ONLY = {"progress", "modules", "emit", "collect", "announce", "standardize", "threshold", "extra", "config"}
API_ONLY |= {"options", "protocol", "training", "extract", "method", "missing_s"}
UNOFFERED = {
    "eval": {"val_split_by", "hard_negative_weight"},
    "predict": {"shard"},
    "finetune-detector": {"momentum", "weight_decay", "warmup_iterations"},
}
CLI_ONLY = {"as_json", "image_option", "no_pretrained", "ctx"}
FUNCTIONS = {
    "slice": [(api.slice_videos, [])],
    "extract": [(api.extract, [api.ExtractConfig])],
    "merge": [(api.merge, [])],
    "label": [(api.label, [api.LabelOptions])],
    "train": [(api.train, [api.TrainConfig, api.SmoothingConfig])],
    "eval": [(api.evaluate, [api.TrainConfig, api.SmoothingConfig, api.EvalOptions])],
    "predict": [
        (api.predict, [api.PredictConfig, api.ExtractConfig, api.SmoothingConfig]),
        (api.live, [api.PredictConfig, api.ExtractConfig, api.SmoothingConfig, api.LiveOptions]),
        (api.run_live, [api.PredictConfig, api.ExtractConfig, api.SmoothingConfig, api.LiveOptions]),
    ],
    "render-skeleton": [(api.render_skeleton, [])],
    "finetune-detector": [(api.finetune_detector, [api.FinetuneConfig])],
    "models list": [(api.models_list, [])],
    "models fetch": [(api.models_fetch, [])],
    "datasets list": [(api.datasets_list, [])],
    "datasets fetch": [(api.datasets_fetch, [])],
}


def _cli_names(command: str) -> set[str]:
    found = app_command()
    for name in command.split():
        found = found.commands[name]
    return {param.name for param in found.params}


def _fields(model) -> set[str]:
    if dataclasses.is_dataclass(model):
        return {field.name for field in dataclasses.fields(model)}
    return set(model.model_fields)


def _api_names(function, models) -> set[str]:
    """What a function takes: its parameters, and the fields of the config models it takes."""
    names = set(inspect.signature(function).parameters)
    names |= {name for model in models for name in _fields(model)}
    return names


@pytest.mark.parametrize("command", sorted(FUNCTIONS))
def test_each_function_takes_its_commands_option_names(command):
    cli = _cli_names(command)
    taken = set().union(*(_api_names(function, models) for function, models in FUNCTIONS[command]))
    missing = sorted(cli - taken - CLI_ONLY)
    assert not missing, f"{command}: options {missing} are neither a parameter nor a field of a config the API takes"
    extra = sorted(taken - cli - API_ONLY - UNOFFERED.get(command, set()))
    assert not extra, f"{command}: the API takes {extra}, which `handover {command}` has no option for"


def test_no_function_takes_settings_it_does_not_name():
    for name in api.__all__:
        if name.islower():
            parameters = inspect.signature(getattr(api, name)).parameters.values()
            assert all(param.kind != param.VAR_KEYWORD for param in parameters), name


def test_every_command_has_its_function():
    commands = {
        " ".join(path)
        for path, command in walk(root_command())
        if path and not hasattr(command, "commands") and not (command.help or "").startswith("Alias of")
    }
    assert commands == set(FUNCTIONS)
    assert {function.__name__ for functions in FUNCTIONS.values() for function, _ in functions} | {
        "read_store",
        "resolved",
    } == {name for name in api.__all__ if name.islower()}


class Stop(Exception):
    """Raised by a stage function replaced by `_stopping`, once it has what it was called with."""


def _stopping(monkeypatch, module, name: str) -> list[dict]:
    """Replace a stage function by one that records its arguments (defaults applied) and raises Stop."""
    calls = []
    signature = inspect.signature(getattr(module, name))

    def record(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        calls.append({key: value for key, value in bound.arguments.items() if key not in ("reporter", "open_source")})
        raise Stop

    record.__signature__ = signature  # so that replacing it again records the stage's arguments by name
    monkeypatch.setattr(module, name, record)
    return calls


def _same_eval(call: dict) -> dict:
    """evaluate's arguments as it reads them: None overrides ignored, lists as lists, `--splits` parsed."""
    from handover_cli.stages.evaluate import parse_splits

    options = call["options"]
    return {
        **call,
        "overrides": {key: value for key, value in call["overrides"].items() if value is not None},
        "options": dataclasses.replace(
            options,
            representation=list(options.representation),
            method=list(options.method),
            splits=parse_splits(options.splits),
        ),
    }


def test_no_settings_are_the_commands_defaults(cli, monkeypatch, workspace, tmp_path):
    import handover_cli.stages.evaluate as evaluate
    import handover_cli.stages.extract as extract
    import handover_cli.stages.live.pipeline as pipeline
    import handover_cli.stages.predict as predict
    import handover_cli.stages.train as train

    store, run, frames = workspace["store"], workspace["run"], make_frames(tmp_path)
    feats = tmp_path / "f.json"
    cases = [
        (train, "train", ["train", store, "-o", tmp_path], lambda: api.train(store, tmp_path)),
        (evaluate, "evaluate", ["eval", store, "-o", tmp_path], lambda: api.evaluate(store, tmp_path)),
        (extract, "extract", ["extract", frames, "-o", feats], lambda: api.extract(frames, feats)),
        (predict, "predict", ["predict", store, "-m", run], lambda: api.predict(store, api.PredictConfig(model=run))),
        (
            pipeline,
            "live_predict",
            ["predict", "--camera", "0", "-m", run],
            lambda: next(api.live(api.PredictConfig(model=run), api.LiveOptions(camera=0))),
        ),
    ]
    for module, name, args, call in cases:
        calls = _stopping(monkeypatch, module, name)
        with pytest.raises(Stop):
            cli(*args)
        with pytest.raises(Stop):
            call()
        by_cli, by_api = calls
        if module is evaluate:
            by_cli, by_api = _same_eval(by_cli), _same_eval(by_api)
        if module in (predict, pipeline):  # the API is handed the lines' models where the command prints them
            assert by_cli.pop("emit") is None and by_api.pop("emit") is not None
        assert by_cli == by_api, name


def _stage_calls(tmp_path: Path, store: Path) -> list[tuple]:
    """(stage module, function, a command line, the same call of the API) for the commands around the pipeline,
    each once with no option and once with every option."""
    clip, out, hopenet, url = tmp_path / "c.mp4", tmp_path / "out", tmp_path / "h.pkl", "http://127.0.0.1:9/f"
    coco, images = tmp_path / "coco.json", tmp_path / "images"
    tune = ["--arch", "mobilenet", "--iterations", "5", "--batch-size", "1", "--lr", "0.01", "--val-fraction", "0.5"]
    tune += ["--min-size", "64", "--max-size", "128", "--rois-per-image", "8", "--from-scratch", "--device", "cpu"]
    tuned = {"arch": "mobilenet", "iterations": 5, "batch_size": 1, "lr": 0.01, "val_fraction": 0.5, "min_size": 64}
    tuned |= {"max_size": 128, "rois_per_image": 8, "from_scratch": True, "device": "cpu", "seed": 3}
    needs = ["--coco", coco, "--images", images, "--categories", "apple", "--categories", "pear", "-o", out]
    pair = ["apple", "pear"]
    slicing = ["--every", "3", "--fps", "5", "--start", "0.5", "--end", "2", "--format", "png", "--quality", "80"]
    return [
        ("stages.slice", "slice_videos", ["slice", clip, "-o", out], lambda: api.slice_videos(clip, out)),
        (
            "stages.slice", "slice_videos", ["slice", clip, "-o", out, *slicing, "--overwrite"],
            lambda: api.slice_videos(
                [clip], out, every=3, fps=5.0, start=0.5, end=2.0, fmt="png", quality=80, overwrite=True
            ),
        ),
        ("stages.extract", "merge_stores", ["merge", store, "-o", out], lambda: api.merge(store, out)),
        (
            "stages.extract", "merge_stores", ["merge", store, clip, "-o", out, "--overwrite"],
            lambda: api.merge([store, str(clip)], out, overwrite=True),
        ),
        (
            "stages.render_skeleton", "render_skeleton_images", ["render-skeleton", store, "-o", out],
            lambda: api.render_skeleton(store, out),
        ),
        (
            "stages.render_skeleton", "render_skeleton_images",
            ["render-skeleton", store, "-o", out, "--size", "64", "--source-size", "640x480"],
            lambda: api.render_skeleton(store, out, size=64, source_size="640x480"),
        ),
        (
            "stages.finetune_detector", "finetune_detector", ["finetune-detector", *needs],
            lambda: api.finetune_detector(api.FinetuneConfig(coco=str(coco), images=str(images), categories=pair), out),
        ),
        (
            "stages.finetune_detector", "finetune_detector", ["finetune-detector", *needs, *tune, "--seed", "3"],
            lambda: api.finetune_detector(
                api.FinetuneConfig(coco=str(coco), images=str(images), categories=pair, **tuned), out
            ),
        ),
        ("perception", "list_models", ["models", "list"], lambda: api.models_list()),
        (
            "perception", "list_models", ["models", "list", "--json", "--headpose-weights", hopenet],
            lambda: api.models_list(headpose_weights=hopenet),
        ),
        ("perception", "fetch_models", ["models", "fetch"], lambda: api.models_fetch()),
        (
            "perception", "fetch_models", ["models", "fetch", "hopenet", "--url", url, "--headpose-weights", hopenet],
            lambda: api.models_fetch("hopenet", url=url, headpose_weights=str(hopenet)),
        ),
        (
            "perception", "fetch_models", ["models", "fetch", "--profile", "fast"],
            lambda: api.models_fetch(profile="fast"),
        ),
        ("datasets", "list_datasets", ["datasets", "list"], lambda: api.datasets_list()),
        (
            "datasets", "list_datasets", ["datasets", "list", "--json", "--root", tmp_path],
            lambda: api.datasets_list(root=tmp_path),
        ),
        ("datasets", "fetch", ["datasets", "fetch", "kwan2020"], lambda: api.datasets_fetch("kwan2020")),
        (
            "datasets", "fetch", ["datasets", "fetch", "kwan2020", "--root", tmp_path, "--url", url, "--deadline", "5"],
            lambda: api.datasets_fetch("kwan2020", root=str(tmp_path), url=url, deadline=5),
        ),
    ]  # fmt: skip


def test_the_commands_around_the_pipeline_and_their_functions_call_the_stage_alike(
    cli, monkeypatch, workspace, tmp_path
):
    for module, name, args, call in _stage_calls(tmp_path, workspace["store"]):
        calls = _stopping(monkeypatch, importlib.import_module(f"handover_cli.{module}"), name)
        with pytest.raises(Stop):
            cli(*args)
        with pytest.raises(Stop):
            call()
        by_cli, by_api = calls
        assert by_cli == by_api, args


def test_label_hands_the_stage_the_options_the_command_builds(cli, monkeypatch, workspace, tmp_path):
    import handover_cli.stages.label as label

    store, csv, other = workspace["store"], tmp_path / "l.csv", tmp_path / "o.json"
    calls = _stopping(monkeypatch, label, "label")
    flags = ["--csv", csv, "--video", "a=1", "--video", "b=0", "--ranges", "c:0-4=u", "--from", other, "--clear"]
    flags += ["--partial", "--summary", "-o", other, "--frames", tmp_path, "--user", "me", "--host", "::1"]
    flags += ["--port", "0"]
    options = {"source": other, "clear": True, "partial": True, "summary": True, "output": other, "frames": tmp_path}
    options |= {"user": "me", "host": "::1", "port": 0}
    for call in (
        lambda: cli("label", store),
        lambda: api.label(store),
        lambda: cli("label", store, *flags),
        lambda: api.label(store, api.LabelOptions(csv_path=csv, video=["a=1", "b=0"], ranges=["c:0-4=u"], **options)),
    ):
        with pytest.raises(Stop):
            call()
    assert [call.pop("announce") for call in calls] == [typer.echo, print, typer.echo, print]
    given = api.LabelOptions(csv_path=csv, video=["a=1", "b=0"], ranges=["c:0-4=u"], **options)
    assert calls == [{"target": store, "options": api.LabelOptions()}] * 2 + [{"target": store, "options": given}] * 2


def test_eval_hands_the_stage_the_options_the_command_builds(cli, monkeypatch, workspace, tmp_path):
    import handover_cli.stages.evaluate as evaluate

    store, splits = workspace["store"], tmp_path / "splits.json"
    calls = _stopping(monkeypatch, evaluate, "evaluate")
    flags = ["-r", "geometry", "-r", "relative", "--method", "logreg", "--splits", "3", "--split-by", "video"]
    flags += ["--seed", "4", "--test-fraction", "0.3", "--splits-file", splits, "--frame-rate", "10", "--jobs", "1"]
    options = {"split_by": "video", "seed": 4, "test_fraction": 0.3, "frame_rate": 10.0, "jobs": 1}
    with pytest.raises(Stop):
        cli("eval", store, "-o", tmp_path / "e", *flags)
    with pytest.raises(Stop):
        protocol = api.EvalOptions(
            representation=["geometry", "relative"], method=["logreg"], splits=3, splits_file=splits, **options
        )
        api.evaluate(store, tmp_path / "e", protocol)
    by_cli, by_api = (_same_eval(call)["options"] for call in calls)
    given = api.EvalOptions(
        representation=["geometry", "relative"], method=["logreg"], splits=3, splits_file=splits, **options
    )
    assert by_cli == by_api == given


def test_the_rule_and_image_options_are_the_configs_fields(cli, monkeypatch, workspace, tmp_path):
    import handover_cli.stages.predict as predict
    import handover_cli.stages.train as train

    store, run = workspace["store"], workspace["run"]
    calls = _stopping(monkeypatch, train, "train")
    ema = api.SmoothingConfig(method="ema", ema_tau=1.5)
    for call in (
        lambda: cli("train", store, "-o", tmp_path, "--smoothing", "ema", "--ema-tau", "1.5"),
        lambda: api.train(store, tmp_path, api.TrainConfig(smoothing=ema)),
        lambda: cli("train", store, "-o", tmp_path, "--image-option", "resolution=96", "--no-pretrained"),
        lambda: api.train(store, tmp_path, api.TrainConfig(extra={"resolution": 96, "pretrained": False})),
    ):
        with pytest.raises(Stop):
            call()
    assert [call["config"].smoothing for call in calls[:2]] == [ema] * 2
    assert [call["config"].extra for call in calls[2:]] == [{"resolution": 96, "pretrained": False}] * 2
    calls = _stopping(monkeypatch, predict, "predict")
    rule = api.SmoothingConfig(method="hysteresis", min_frames=2)
    with pytest.raises(Stop):
        cli("predict", store, "-m", run, "--smoothing", "hysteresis", "--min-frames", "2")
    with pytest.raises(Stop):
        api.predict(store, api.PredictConfig(model=run, smoothing=rule))
    assert [call["config"].smoothing for call in calls] == [rule] * 2


def test_every_command_calls_its_function(cli, monkeypatch, workspace, tmp_path):
    """The command line is a layer over the API: each command parses its options and calls its function."""
    store, run, clip, out = workspace["store"], workspace["run"], tmp_path / "c.mp4", tmp_path / "out"
    coco = ["--coco", tmp_path / "coco.json", "--images", tmp_path, "--categories", "apple"]
    commands = {
        "slice_videos": ["slice", clip, "-o", out],
        "extract": ["extract", tmp_path, "-o", out],
        "merge": ["merge", store, "-o", out],
        "label": ["label", store, "--summary"],
        "train": ["train", store, "-o", out],
        "evaluate": ["eval", store, "-o", out],
        "predict": ["predict", store, "-m", run],
        "run_live": ["predict", "--camera", "0", "-m", run],
        "render_skeleton": ["render-skeleton", store, "-o", out],
        "finetune_detector": ["finetune-detector", *coco, "-o", out],
        "models_list": ["models", "list"],
        "models_fetch": ["models", "fetch"],
        "datasets_list": ["datasets", "list"],
        "datasets_fetch": ["datasets", "fetch", "kwan2020"],
    }
    for name, args in commands.items():
        calls = _stopping(monkeypatch, api, name)
        with pytest.raises(Stop):
            cli(*args)
        assert len(calls) == 1, name
    assert set(commands) | {"live", "read_store", "resolved"} == {name for name in api.__all__ if name.islower()}


def test_a_wrong_type_is_a_config_error_naming_the_setting(workspace, tmp_path):
    store, run = workspace["store"], workspace["run"]
    config = api.PredictConfig(model=run)
    cases = [
        (lambda: api.evaluate(store, tmp_path, jobs=2), None),
        (
            lambda: next(api.live(config, {"camera": 0})),
            "options: Input should be an instance of LiveOptions",
        ),
        (lambda: api.train(store, tmp_path, frame_rate="30"), "frame_rate '30': Input should be a valid number"),
        (
            lambda: api.train(store, tmp_path, {"method": "hgb"}),
            "config: Input should be an instance of TrainConfig",
        ),
        (lambda: api.train(123, tmp_path), "feats 123: Input should be a valid string"),
        (lambda: api.predict(store, run), f"config {run!r}: Input should be an instance of PredictConfig"),
        (lambda: api.predict(store, config, collect="no"), "collect 'no': Input should be a valid boolean"),
        (lambda: api.label(store, {"port": 80}), "options: Input should be an instance of LabelOptions"),
        (
            lambda: api.extract(tmp_path, tmp_path / "f.json", ray_workers=2.0),
            "ray_workers 2.0: Input should be a valid integer",
        ),
        # a config that is a dataclass has its fields checked too: before, these ran into an AttributeError or
        # were taken as true
        (
            lambda: api.predict(store, api.PredictConfig(model=run, smoothing={"method": "ema"})),
            "smoothing: Input should be an instance of SmoothingConfig",
        ),
        (
            lambda: api.predict(store, api.PredictConfig(model=run, events="yes")),
            "events 'yes': Input should be a valid boolean",
        ),
        (
            lambda: api.evaluate(store, tmp_path, api.EvalOptions(jobs="1")),
            "jobs '1': Input should be a valid integer",
        ),
    ]
    for call, line in cases:
        with pytest.raises(TypeError if line is None else ConfigError) as err:
            call()
        if line is not None:
            assert str(err.value) == line


def test_a_configs_paths_may_be_text_as_every_path_the_api_takes(workspace, tmp_path):
    out = tmp_path / "predictions.jsonl"
    config = api.PredictConfig(model=str(workspace["run"]), output=str(out))
    assert (config.model, config.output) == (workspace["run"], out)
    lines = api.predict(workspace["store"], config, progress=False)
    assert len(out.read_text().splitlines()) == len(lines) > 0
    assert api.EvalOptions(splits_file="splits.json").splits_file == Path("splits.json")


def _option_kinds(command: str) -> dict[str, tuple[type, bool]]:
    """Each option of the command as its declaration types it: (the scalar type, whether None is a value)."""
    *groups, name = command.split()
    found = app
    for group in groups:
        found = next(info.typer_instance for info in found.registered_groups if info.name == group)
    callback = next(info.callback for info in found.registered_commands if info.name == name)
    kinds = {}
    for name, hint in typing.get_type_hints(callback).items():
        args = [arg for arg in typing.get_args(hint) if arg is not type(None)] or [hint]
        scalar = typing.get_args(args[0])[0] if typing.get_origin(args[0]) is list else args[0]
        kinds[name] = (scalar, type(None) in typing.get_args(hint))
    return kinds


# Per scalar type, values of another type: "2" is no number, 2.5 no whole number, "no" no bool, 7 no text or path.
WRONG = {int: ["2", 2.5], float: ["2.5", "x"], bool: ["no", "yes", ""], str: [7], Path: [7]}
# The options whose API type takes a number where the command takes text (`window=3`, `splits=5`): 2.5 is neither.
NUMBERS_TOO = {"window", "splits"}


def _wrong_calls(workspace) -> list[tuple]:
    """(function, its base arguments, parameter, wrong value) for every parameter of every function that is one of
    its command's options (the rest are the config models' fields, which the models check)."""
    store, run, folder = workspace["store"], workspace["run"], workspace["folder"]
    tune = api.FinetuneConfig(coco=str(folder / "none.json"), images=str(folder), categories=["apple"])
    bases = [
        (api.extract, "extract", {"inputs": folder, "output": folder / "f.json", "config": PIXELS}),
        (api.label, "label", {"target": store}),
        (api.train, "train", {"feats": store, "output": folder / "t"}),
        (api.evaluate, "eval", {"feats": store, "output": folder / "e"}),
        (api.predict, "predict", {"inputs": store, "config": api.PredictConfig(model=run)}),
        (api.live, "predict", {"config": api.PredictConfig(model=run), "options": api.LiveOptions(source="none.mp4")}),
        (api.slice_videos, "slice", {"inputs": folder / "none.mp4", "output": folder / "sliced"}),
        (api.merge, "merge", {"stores": [store], "output": folder / "merged.json"}),
        (api.render_skeleton, "render-skeleton", {"feats": folder / "none.json", "output": folder / "png"}),
        (api.finetune_detector, "finetune-detector", {"config": tune, "output": folder / "d"}),
        (api.models_list, "models list", {}),
        (api.models_fetch, "models fetch", {"names": ["nothing"]}),
        (api.datasets_list, "datasets list", {"root": folder / "none"}),
        (api.datasets_fetch, "datasets fetch", {"name": "nothing", "root": folder / "none"}),
    ]
    calls = []
    for function, command, base in bases:
        parameters = inspect.signature(function).parameters
        for name, (scalar, optional) in _option_kinds(command).items():
            if name in ("ctx", "return", *CLI_ONLY) or name not in parameters:
                continue
            values = [2.5] if name in NUMBERS_TOO else list(WRONG[scalar])
            calls += [(function, base, name, value) for value in values + ([] if optional else [None])]
    return calls


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_option_of_every_function_refuses_a_wrong_type(workspace, data):
    function, base, name, value = data.draw(st.sampled_from(_wrong_calls(workspace)))
    with pytest.raises(ConfigError) as err:
        result = function(**{**base, name: value})
        next(result) if function is api.live else None
    assert err.value.field == name


def test_the_docs_table_gives_each_functions_defaults_as_its_signature_has_them():
    table = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text()
    checked = 0
    for name, arguments in re.findall(r"^\| `api\.(\w+)\((.*?)\)`", table, flags=re.MULTILINE):
        parameters = inspect.signature(getattr(api, name)).parameters
        for argument in (part.strip() for part in arguments.split(",")):
            setting, _, written = argument.partition("=")
            if not written or setting not in parameters:
                continue  # positional
            default = parameters[setting].default
            assert ast.literal_eval(written) == (str(default) if isinstance(default, Path) else default), argument
            checked += 1
    assert checked >= 8


def test_every_call_in_the_api_docstring_binds_to_its_function():
    """The package docstring's examples are calls a reader copies: each `api.NAME(...)` takes those arguments."""
    example = "\n".join(line[4:] for line in api.__doc__.splitlines() if line.startswith("    "))
    calls = [
        node
        for node in ast.walk(ast.parse(example))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and ast.unparse(node.func.value) == "api"
    ]
    for call in calls:
        keywords = {keyword.arg: None for keyword in call.keywords}
        signature = inspect.signature(getattr(api, call.func.attr))
        signature.bind(*call.args, **keywords)  # a TypeError names the argument it does not take
    assert len(calls) >= 6
