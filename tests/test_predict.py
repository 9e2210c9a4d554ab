from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from fake_perception import write_png
from helpers import Cli, one_error_line
from rich.console import Console

from handover_cli.config import PredictConfig
from handover_cli.console import QUIET, Reporter
from handover_cli.dev.synthetic import legacy_items, synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_json, sha256_file
from handover_cli.labels.book import LabelBook
from handover_cli.labels.payloads import frames_answer
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.mlp import fit_mlp
from handover_cli.learning.option_values import make_config
from handover_cli.learning.temporal import SmoothingConfig, hysteresis, onset_events
from handover_cli.render import drawing
from handover_cli.schemas import (
    ClipSource,
    FeatureStore,
    FrameRecord,
    PredictionLine,
    TrainConfig,
    load_feature_store,
)
from handover_cli.session import classify as session_module
from handover_cli.session.classify import PredictSession
from handover_cli.session.keep_events import KEEP_AFTER_S, KEEP_BEFORE_S
from handover_cli.stages import predict as predict_stage
from handover_cli.stages.predict import in_video_order, predict
from handover_cli.stages.train import train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small synthetic store (with some unreadable frames) and an MLP trained on it by `handover train`."""
    folder = tmp_path_factory.mktemp("trained")
    store = synthetic_store(n_videos=4, frames_per_video=20, seed=3, p_bad=0.1)
    store_path = write_store(store, folder / "feats.json")
    config = make_config(representation="relative", hidden=[16], epochs=100, patience=0, val_fraction=0.0, method="mlp")
    run_dir = folder / "runs" / "small"
    train(store_path, run_dir, config, QUIET)
    # the same fit in memory (training is deterministic): what the saved checkpoint must reproduce
    predictor = fit_mlp([record for record in store.frames if record.ok], config, folder, QUIET)
    return {"store": store, "store_path": store_path, "predictor": predictor, "run_dir": run_dir}


def loud() -> Reporter:
    """Notices on stderr without rich's line wrapping, so they can be compared whole."""
    return Reporter(console=Console(stderr=True, width=10_000, highlight=False))


def read_lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def frame_lines(lines: list[dict]) -> list[dict]:
    return [line for line in lines if "event" not in line]


def test_checkpoint_round_trip_gives_the_in_memory_probabilities(trained, tmp_path):
    out = tmp_path / "predictions.jsonl"
    summary = predict([trained["store_path"]], PredictConfig(model=trained["run_dir"], output=out, events=False))
    lines = read_lines(out)
    records = in_video_order(trained["store"].frames)
    assert [line["key"] for line in lines] == [record.key for record in records]
    ok = [record for record in records if record.ok]
    expected = trained["predictor"].predict_proba(ok).tolist()
    assert [line["probability"] for line in lines if line["status"] == "ok"] == expected
    assert [line["decision"] for line in lines if line["status"] == "ok"] == [int(p >= 0.5) for p in expected]
    assert summary.frames == len(records)
    assert summary.handover == sum(int(p >= 0.5) for p in expected)
    for line in lines:
        PredictionLine.model_validate(line)


def test_lines_carry_the_model_features_and_error_frames_have_no_decision(trained, tmp_path):
    out = tmp_path / "p.jsonl"
    predict([trained["store_path"]], PredictConfig(model=trained["run_dir"], output=out))
    lines = frame_lines(read_lines(out))
    names = trained["predictor"].feature_names
    bad = [line for line in lines if line["status"] != "ok"]
    assert bad, "the fixture store holds unreadable frames"
    for line in bad:
        assert (line["probability"], line["decision"], line["has_object"], line["features"]) == (None, None, None, {})
    good = [line for line in lines if line["status"] == "ok"]
    assert all(list(line["features"]) == names for line in good)
    no_object = [line for line in good if not line["has_object"]]
    assert no_object and all(line["probability"] == 0.0 and line["decision"] == 0 for line in no_object)
    first = next(r for r in in_video_order(trained["store"].frames) if r.ok)
    assert good[0]["features"]["object_present"] == 1.0
    assert good[0]["key"] == first.key


def test_predicting_again_from_a_loaded_checkpoint_matches(trained):
    loaded = load_predictor(trained["run_dir"])
    ok = [record for record in trained["store"].frames if record.ok]
    assert np.array_equal(loaded.predict_proba(ok), trained["predictor"].predict_proba(ok))


def test_hysteresis_per_video_and_onset_events_follow_their_frames(trained, tmp_path):
    out = tmp_path / "p.jsonl"
    smoothing = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_frames=2)
    summary = predict([trained["store_path"]], PredictConfig(model=trained["run_dir"], output=out, smoothing=smoothing))
    lines = read_lines(out)
    frames = frame_lines(lines)
    expected_events = []
    for video in dict.fromkeys(line["video_name"] for line in frames):
        ok = [line for line in frames if line["video_name"] == video and line["status"] == "ok"]
        decisions = hysteresis([line["probability"] for line in ok], on=0.6, off=0.4, min_frames=2)
        assert [line["decision"] for line in ok] == decisions
        expected_events += onset_events(
            decisions, [line["frame"] for line in ok], [line["time_s"] for line in ok], video
        )
    events = [line for line in lines if "event" in line]
    assert events == expected_events
    assert len(events) >= 2 and summary.events == len(events)
    for i, line in enumerate(lines):
        if "event" in line:  # each event directly follows the frame whose decision changed
            assert (lines[i - 1]["video_name"], lines[i - 1]["frame"]) == (line["video_name"], line["frame"])


def test_store_with_several_videos_smooths_each_video_on_its_own(trained, tmp_path):
    """Reversing the store's frame order changes nothing: frames are put in video, then frame, order."""
    shuffled = trained["store"].model_copy(update={"frames": list(reversed(trained["store"].frames))})
    path = tmp_path / "reversed.json"
    atomic_write_json(path, shuffled)
    smoothing = SmoothingConfig(method="ema", ema_alpha=0.5)
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    predict([trained["store_path"]], PredictConfig(model=trained["run_dir"], output=a, smoothing=smoothing))
    predict([path], PredictConfig(model=trained["run_dir"], output=b, smoothing=smoothing))
    by_key_a = {line["key"]: line for line in frame_lines(read_lines(a))}
    by_key_b = {line["key"]: line for line in frame_lines(read_lines(b))}
    assert list(by_key_a) != list(by_key_b) and sorted(by_key_a) == sorted(by_key_b)
    for key, line in by_key_a.items():
        # the same up to float rounding: the classifier sees the frames in another batch order
        assert line["decision"] == by_key_b[key]["decision"]
        assert line["smoothed"] == pytest.approx(by_key_b[key]["smoothed"], abs=1e-6)
    first_ok = next(line for line in frame_lines(read_lines(a)) if line["status"] == "ok")
    assert first_ok["smoothed"] == first_ok["probability"]


def test_legacy_store_is_read_with_a_notice(trained, tmp_path, capsys):
    path = tmp_path / "legacy.json"
    path.write_text(json.dumps(legacy_items(trained["store"])))
    out = tmp_path / "p.jsonl"
    predict([path], PredictConfig(model=trained["run_dir"], output=out), reporter=loud())
    assert len(read_lines(out)) >= len(trained["store"].frames)
    assert "legacy list layout" in capsys.readouterr().err


def test_object_classes_differing_from_training_warn_in_one_line(trained, tmp_path, capsys):
    store: FeatureStore = trained["store"]
    other = store.model_copy(update={"meta": store.meta.model_copy(update={"object_classes": ["cup"]})})
    path = tmp_path / "cups.json"
    atomic_write_json(path, other)
    predict([path], PredictConfig(model=trained["run_dir"], output=tmp_path / "p.jsonl"), reporter=loud())
    err = capsys.readouterr().err
    warning = (
        f"warning: {path} has object classes cup but the model was trained on apple; predictions may be unreliable"
    )
    assert warning + "\n" in err


def test_annotate_from_a_store_skips_missing_images_with_a_notice(trained, tmp_path, capsys):
    records = in_video_order(trained["store"].frames)[:3]
    frames = tmp_path / "frames"
    frames.mkdir()
    updated = []
    for i, record in enumerate(records):
        file = f"frames/{record.video_name}_{record.frame}.jpg"
        if i < 2:
            cv2.imwrite(str(tmp_path / file), np.zeros((480, 640, 3), np.uint8))
        updated.append(record.model_copy(update={"file": file}))
    path = tmp_path / "feats.json"
    atomic_write_json(path, FeatureStore(meta=trained["store"].meta, frames=updated))
    annotated = tmp_path / "annotated"
    summary = predict(
        [path],
        PredictConfig(model=trained["run_dir"], output=tmp_path / "p.jsonl", annotate=annotated),
        reporter=loud(),
    )
    written = sorted(p.name for p in annotated.iterdir())
    assert written == [f"{r.video_name}_{r.frame:06d}.jpg" for r in records[:2]]
    assert summary.annotated == 2
    image = cv2.imread(str(annotated / written[0]))
    assert image.shape == (480, 640, 3) and image[2].any()  # the banner is drawn
    missing = tmp_path / updated[2].file
    assert f"annotate: skipped 1 frames whose images are missing (first: {missing})" in capsys.readouterr().err
    lines = read_lines(tmp_path / "p.jsonl")
    assert [line["file"] for line in frame_lines(lines)] == [f"frames/{r.video_name}_{r.frame}.jpg" for r in records]


# --- bad inputs -----------------------------------------------------------------------------------


def test_missing_model_folder(cli, trained, tmp_path):
    result = cli("predict", trained["store_path"], "--model", tmp_path / "nope")
    assert result.exit_code == 1
    message = f"{tmp_path / 'nope'}: no such model folder; give the folder `handover train -o` wrote"
    assert result.stderr == f"error: {message}\n"


def test_not_a_run_folder(cli, trained, tmp_path):
    result = cli("predict", trained["store_path"], "--model", tmp_path)
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {tmp_path / 'model.pt'}: no trained model here; train one with `handover train FEATS -o {tmp_path}`\n"
    )


def test_an_eval_folder_as_the_model_is_named_as_evals(cli, trained, tmp_path):
    (tmp_path / "splits.json").write_text("{}")
    result = cli("predict", trained["store_path"], "--model", tmp_path)
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {tmp_path}: holds `handover eval`'s splits.json, not a trained model; give the -o folder of "
        "`handover train`\n"
    )


def test_corrupt_checkpoint(cli, trained, tmp_path):
    (tmp_path / "model.pt").write_bytes(b"not a checkpoint")
    result = cli("predict", trained["store_path"], "--model", tmp_path)
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {tmp_path / 'model.pt'}: not a readable checkpoint (UnpicklingError); train the model again\n"
    )


def test_input_that_does_not_exist(cli, trained, tmp_path):
    result = cli("predict", tmp_path / "missing.jpg", "--model", trained["run_dir"])
    assert result.exit_code == 1
    assert result.stderr == f"error: {tmp_path / 'missing.jpg'}: no such file or folder\n"


def test_unsupported_file_type(cli, trained, tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    result = cli("predict", path, "--model", trained["run_dir"])
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {path}: unsupported file type '.txt'; give an image (.jpg, .png, ...), a video (.mp4, .avi, ...), "
        "a folder of images or a feature store (.json)\n"
    )


def test_empty_folder(cli, trained, tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    (folder / "readme.txt").write_text("no images")
    result = cli("predict", folder, "--model", trained["run_dir"])
    assert result.exit_code == 1
    assert result.stderr == f"error: {folder}: folder holds no images; give a folder of frames (.jpg, .png, ...)\n"


def test_a_bad_input_fails_before_any_output(trained, tmp_path):
    out = tmp_path / "p.jsonl"
    with pytest.raises(InputError):
        predict([trained["store_path"], tmp_path / "missing.json"], PredictConfig(model=trained["run_dir"], output=out))
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


# --- images and videos, with fake perception modules ---------------------------------------------


class FakeModule:
    """A perception module that answers from a bright/dark lookup: bright images get `bright`'s detections."""

    def __init__(self, role: str, bright, dark):
        self.role = role
        self.bright, self.dark = bright, dark
        self.loads = 0

    def models(self) -> list:
        return []

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device, precision) -> None:
        self.loads += 1

    def __call__(self, images: list[np.ndarray]) -> list:
        return [self.bright if image.mean() > 127 else self.dark for image in images]


@pytest.fixture(scope="module")
def lookup(trained):
    """The most confident handover and non-handover frames (with an object) of the store, and fake modules
    that give bright images the first one's detections and dark images the second one's."""
    ok = [record for record in trained["store"].frames if record.ok and record.object_detection.selected is not None]
    probabilities = trained["predictor"].predict_proba(ok)
    positive, negative = ok[int(np.argmax(probabilities))], ok[int(np.argmin(probabilities))]
    assert probabilities.max() > 0.8 and probabilities.min() < 0.2

    def modules() -> dict:
        heads = (positive.head_pose_estimation.predictions, negative.head_pose_estimation.predictions)
        return {
            "object": FakeModule("object", positive.object_detection, negative.object_detection),
            "keypoints": FakeModule("keypoints", positive.keypoint_detection, negative.keypoint_detection),
            "headpose": FakeModule("headpose", *heads),
        }

    return {
        "modules": modules,
        "p_positive": float(probabilities.max()),
        "p_negative": float(probabilities.min()),
    }


def extraction():
    from handover_cli.stages.extract import ExtractConfig

    return ExtractConfig(device="cpu", precision="fp32", workers=0, batch_size=2)


def write_image(path: Path, value: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((480, 640, 3), value, np.uint8))
    return path


def write_video(path: Path, values: list[int], fps: float = 10.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (640, 480))
    for value in values:
        writer.write(np.full((480, 640, 3), value, np.uint8))
    writer.release()
    return path


def test_images_and_a_folder_with_fake_modules(trained, lookup, tmp_path):
    folder = tmp_path / "frames" / "clip"
    write_image(folder / "clip_000000.jpg", 0)
    write_image(folder / "clip_000010.jpg", 255)
    single = write_image(tmp_path / "one.png", 255)
    modules = lookup["modules"]()
    out = tmp_path / "p.jsonl"
    config = PredictConfig(model=trained["run_dir"], output=out, extract=extraction())
    predict([tmp_path / "frames", single], config, modules=modules)
    lines = read_lines(out)
    assert [(line["key"], line["file"]) for line in lines] == [
        ("clip/0", "frames/clip/clip_000000.jpg"),
        ("clip/10", "frames/clip/clip_000010.jpg"),
        (f"{tmp_path.name}/one.png", "one.png"),
    ]
    assert [line["probability"] for line in lines] == pytest.approx(
        [lookup["p_negative"], lookup["p_positive"], lookup["p_positive"]], abs=1e-6
    )
    assert [line["decision"] for line in lines] == [0, 1, 1]
    assert modules["object"].loads == 1  # consecutive image inputs share one extraction run


def test_an_undecodable_image_gets_a_line_without_decision(trained, lookup, tmp_path):
    write_image(tmp_path / "in" / "a_000001.jpg", 255)
    (tmp_path / "in" / "a_000002.jpg").write_bytes(b"not a jpeg")
    out = tmp_path / "p.jsonl"
    config = PredictConfig(model=trained["run_dir"], output=out, annotate=tmp_path / "ann", extract=extraction())
    summary = predict([tmp_path / "in"], config, modules=lookup["modules"]())
    good, bad = read_lines(out)
    assert good["decision"] == 1
    assert bad["status"].startswith("error: ")
    assert (bad["probability"], bad["decision"], bad["has_object"]) == (None, None, None)
    assert (summary.frames, summary.not_classified, summary.annotated) == (2, 1, 1)


def test_extraction_uses_the_model_object_classes_unless_told_and_warns_when_they_differ(
    trained, lookup, tmp_path, capsys, monkeypatch
):
    from handover_cli.perception import loop as perception_loop

    run_dir = tmp_path / "run"
    shutil.copytree(trained["run_dir"], run_dir)
    run = json.loads((run_dir / "config.json").read_text())
    run["meta"]["config"]["object_classes"] = ["banana"]
    (run_dir / "config.json").write_text(json.dumps(run))
    seen = []
    real = perception_loop.iter_extract

    def spy(paths, config, **kwargs):
        seen.append(config.object_classes)
        return real(paths, config, **kwargs)

    monkeypatch.setattr(perception_loop, "iter_extract", spy)
    image = write_image(tmp_path / "one.png", 255)
    for options in (extraction(), extraction().model_copy(update={"object_classes": ["cup"]})):
        config = PredictConfig(model=run_dir, output=tmp_path / "p.jsonl", extract=options)
        predict([image], config, modules=lookup["modules"](), reporter=loud())
    assert seen == [["banana"], ["cup"]]
    err = capsys.readouterr().err
    assert err.count("warning: ") == 1
    assert "warning: --object-classes has object classes cup but the model was trained on banana;" in err


def test_annotate_images_writes_one_jpeg_per_frame(trained, lookup, tmp_path):
    write_image(tmp_path / "in" / "a_000001.jpg", 255)
    write_image(tmp_path / "in" / "a_000002.jpg", 0)
    config = PredictConfig(
        model=trained["run_dir"], output=tmp_path / "p.jsonl", annotate=tmp_path / "ann", extract=extraction()
    )
    summary = predict([tmp_path / "in"], config, modules=lookup["modules"]())
    assert sorted(p.name for p in (tmp_path / "ann").iterdir()) == ["in_000001.jpg", "in_000002.jpg"]
    assert summary.annotated == 2
    banner = cv2.cvtColor(cv2.imread(str(tmp_path / "ann" / "in_000001.jpg")), cv2.COLOR_BGR2RGB)[3, 630]
    assert np.abs(banner.astype(int) - drawing.HANDOVER_COLOUR).max() < 40


def test_video_gives_onset_events_and_an_annotated_mp4(trained, lookup, tmp_path):
    video = write_video(tmp_path / "clip.mp4", [0] * 4 + [255] * 5 + [0] * 3)
    out = tmp_path / "p.jsonl"
    config = PredictConfig(model=trained["run_dir"], output=out, annotate=tmp_path / "ann", extract=extraction())
    summary = predict([video], config, modules=lookup["modules"]())
    lines = read_lines(out)
    events = [line for line in lines if "event" in line]
    assert events == [
        {"event": "handover_start", "time": 0.4, "frame": 4, "video_name": "clip"},
        {"event": "handover_end", "time": 0.9, "frame": 9, "video_name": "clip"},
    ]
    assert [line["decision"] for line in frame_lines(lines)] == [0] * 4 + [1] * 5 + [0] * 3
    assert lines[5] == events[0]  # right after frame 4's line
    assert summary.events == 2
    capture = cv2.VideoCapture(str(tmp_path / "ann" / "clip.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    assert capture.get(cv2.CAP_PROP_FPS) == pytest.approx(10.0)
    capture.release()
    assert [p.name for p in (tmp_path / "ann").iterdir()] == ["clip.mp4"]


def test_video_with_hysteresis_delays_the_onset(trained, lookup, tmp_path):
    video = write_video(tmp_path / "clip.mp4", [0] * 2 + [255] * 5 + [0] * 4 + [255])
    smoothing = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_frames=3)
    out = tmp_path / "p.jsonl"
    config = PredictConfig(model=trained["run_dir"], output=out, smoothing=smoothing, extract=extraction())
    predict([video], config, modules=lookup["modules"]())
    events = [(line["event"], line["frame"]) for line in read_lines(out) if "event" in line]
    assert events == [("handover_start", 4), ("handover_end", 9)]


def test_stdout_holds_only_json_lines(cli, trained, tmp_path):
    result = cli("predict", trained["store_path"], "--model", trained["run_dir"], "--smooth", "ema")
    assert result.exit_code == 0, result.stderr
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(frame_lines(lines)) == len(trained["store"].frames)
    assert "predicted 80 frames" in result.stderr


@pytest.mark.slow  # about 40 s on 2 shared cores: four detector architectures are built and loaded
def test_real_modules_with_stand_in_weights(cli, trained, standin_torch_home, astronaut_path, tmp_path):
    """The production perception path end to end (random stand-in weights: the detections mean nothing)."""
    out = tmp_path / "p.jsonl"
    result = cli(
        "predict", astronaut_path, "--model", trained["run_dir"], "-o", out, "--annotate", tmp_path / "ann",
        "--device", "cpu", "--precision", "fp32", "--min-size", "160", "--max-size", "160", "--workers", "0",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    (line,) = read_lines(out)
    PredictionLine.model_validate(line)
    assert line["status"] == "ok" and line["decision"] in (0, 1)
    assert [p.name for p in (tmp_path / "ann").iterdir()] == ["fixtures_000000.jpg"]


def test_an_image_method_model_is_refused_in_one_line(trained, tmp_path, monkeypatch):
    from handover_cli.session import classify as stage

    image_model = type("ImageModel", (), {"config": make_config(method="e2e-alexnet")})()
    monkeypatch.setattr(stage, "load_predictor", lambda run_dir: image_model)
    with pytest.raises(InputError) as err:
        predict([trained["store_path"]], PredictConfig(model=tmp_path))
    assert str(err.value) == (
        f"{tmp_path}: method e2e-alexnet classifies pixels, not features; "
        "`handover predict` takes feature models (--method mlp)"
    )


def test_bad_smoothing_option_is_one_line(cli, trained):
    result = cli("predict", trained["store_path"], "--model", trained["run_dir"], "--smooth", "median")
    assert result.exit_code == 1
    assert result.stderr == "error: --smoothing 'median': must be 'none', 'ema' or 'hysteresis'\n"
    assert result.stdout == ""


def test_a_closed_stdout_stops_quietly(trained, monkeypatch, capsys):
    class ClosedPipe:
        def write(self, text: str) -> None:
            raise BrokenPipeError

        def flush(self) -> None:
            pass

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    summary = predict([trained["store_path"]], PredictConfig(model=trained["run_dir"]), reporter=loud())
    assert summary.frames == 0
    assert "stdout was closed by its reader; stopped\n" in capsys.readouterr().err


def test_any_matches_a_model_trained_on_every_class_but_person(trained, lookup, tmp_path, capsys):
    from handover_cli.perception.objects import resolve_classes
    from handover_cli.vocab import COCO_CATEGORIES

    run_dir = tmp_path / "run"
    shutil.copytree(trained["run_dir"], run_dir)
    run = json.loads((run_dir / "config.json").read_text())
    run["meta"]["config"]["object_classes"] = resolve_classes(["any"], COCO_CATEGORIES)
    (run_dir / "config.json").write_text(json.dumps(run))
    image = write_image(tmp_path / "one.png", 255)
    options = extraction().model_copy(update={"object_classes": ["any"]})
    predict([image], PredictConfig(model=run_dir, output=tmp_path / "p.jsonl", extract=options),
            modules=lookup["modules"](), reporter=loud())  # fmt: skip
    assert "warning: " not in capsys.readouterr().err


# --- kept clips (--keep-events) -------------------------------------------------------------------


def _store_with_images(trained, tmp_path: Path) -> Path:
    """The trained store again, each frame with a small image of its own beside it."""
    (tmp_path / "frames").mkdir()
    records = []
    for record in in_video_order(trained["store"].frames):
        file = f"frames/{record.video_name}_{record.frame}.png"
        cv2.imwrite(str(tmp_path / file), np.full((24, 32, 3), record.frame % 250, np.uint8))
        records.append(record.model_copy(update={"file": file, "sha256": sha256_file(tmp_path / file)}))
    path = tmp_path / "feats.json"
    atomic_write_json(path, FeatureStore(meta=trained["store"].meta, frames=records))
    return path


def test_keep_events_keeps_each_start_as_a_labellable_clip_with_its_images(cli, trained, tmp_path):
    path = _store_with_images(trained, tmp_path)
    out, kept = tmp_path / "p.jsonl", tmp_path / "kept"
    smoothing = SmoothingConfig(method="hysteresis", on=0.6, off=0.4, min_frames=2)
    predict([path], PredictConfig(model=trained["run_dir"], output=out, smoothing=smoothing, keep_events=kept))
    lines = read_lines(out)
    starts = [line for line in lines if line.get("event") == "handover_start"]
    assert len(starts) >= 2
    assert sorted(p.name for p in kept.glob("*.json")) == sorted(
        f"{s['video_name']}_{s['frame']:06d}.json" for s in starts
    )
    for start in starts:
        clip_path = kept / f"{start['video_name']}_{start['frame']:06d}.json"
        clip = load_feature_store(clip_path)
        assert clip.meta.clip == ClipSource(
            source=str(path), video_name=start["video_name"], frame=start["frame"], time_s=start["time"],
            before_s=KEEP_BEFORE_S, after_s=KEEP_AFTER_S,
        )  # fmt: skip
        within = [
            line["key"]
            for line in frame_lines(lines)
            if line["video_name"] == start["video_name"]
            and start["time"] - KEEP_BEFORE_S - 1e-6 <= line["time_s"] <= start["time"] + KEEP_AFTER_S + 1e-6
        ]
        assert [record.key for record in clip.frames] == within  # the original keys, 3 s before to 2 s after
        assert all(record.label is None for record in clip.frames)
        assert clip.meta.models == trained["store"].meta.models
        # the labeller shows each frame's own picture, kept beside the clip
        answer = frames_answer(LabelBook.open(clip_path))
        assert [frame["image"] for frame in answer["frames"]] == [f"/files/{record.file}" for record in clip.frames]
        for record in clip.frames:
            assert sha256_file(clip_path.parent / record.file) == record.sha256
    first = kept / f"{starts[0]['video_name']}_{starts[0]['frame']:06d}.json"
    assert cli("label", first, "--ranges", f"{starts[0]['video_name']}:0-100000=0").exit_code == 0
    assert {record.label for record in load_feature_store(first).frames} == {0}
    # a store from before clips loads as it did, and writes no clip field
    assert "clip" not in (tmp_path / "feats.json").read_text()


def test_predict_refuses_to_draw_a_store_frame_on_an_image_with_another_hash(cli, trained, tmp_path):
    image = write_png(tmp_path / "cam" / "b.png")
    first, *others = in_video_order(trained["store"].frames)
    record = first.model_copy(update={"file": "cam/b.png", "sha256": "0" * 64})
    feats = tmp_path / "feats.json"
    atomic_write_json(feats, FeatureStore(meta=trained["store"].meta, frames=[record, *others]))
    result = cli("predict", feats, "-m", trained["run_dir"], "--annotate", tmp_path / "annotated")
    assert one_error_line(result) == (
        f"error: {image}: is not the image of frame {first.key} in the store (its sha256 differs); "
        "restore the frames the store was extracted from, or re-extract it"
    )


class _NanPredictor:
    config = TrainConfig()

    def predict_proba(self, records):
        return np.full(len(records), np.nan, dtype=np.float32)


def test_predict_never_writes_a_nan_probability(tmp_path, monkeypatch):
    feats = write_store(synthetic_store(1, 6, seed=0), tmp_path / "feats.json")
    monkeypatch.setattr(predict_stage, "load_model", lambda run_dir: (_NanPredictor(), session_module.TrainedOn()))
    out = tmp_path / "predictions.jsonl"
    with pytest.raises(InputError) as caught:
        predict_stage.predict([feats], predict_stage.PredictConfig(model=tmp_path, output=out))
    first = next(record for record in load_feature_store(feats).frames if record.ok)
    assert str(caught.value) == f"frame {first.key}: the model's probability is not finite; train the model again"
    assert not out.exists()


# --- an hgb run that looks back: inputs kept apart, a frame's cost, its config.json -----------------------------------


@pytest.fixture(scope="module")
def trained_hgb(tmp_path_factory) -> tuple[Path, Path]:
    """A store and an hgb run on it that looks back: a window of 10 frames over a context of 2."""
    folder = tmp_path_factory.mktemp("run")
    feats = write_store(synthetic_store(3, 20, seed=0), folder / "feats.json")
    result = Cli()("-q", "train", feats, "-o", folder / "run", "--method", "hgb", "--window", "10", "--context", "2")
    assert result.exit_code == 0, result.output
    return feats, folder / "run"


def _lines(result) -> list[dict]:
    assert result.exit_code == 0, result.output
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_the_same_store_twice_gives_the_same_lines_twice(cli, trained_hgb):
    feats, run = trained_hgb
    once = _lines(cli("-q", "predict", feats, "-m", run, "--smooth", "hysteresis", "--no-features"))
    twice = _lines(cli("-q", "predict", feats, feats, "-m", run, "--smooth", "hysteresis", "--no-features"))
    assert any("event" in line for line in once)
    assert twice == once + once


def _walks(monkeypatch) -> list[int]:
    """Counts every read and write of a record's link to its previous frame."""
    count = [0]
    link = FrameRecord.previous

    def read(record):
        count[0] += 1
        return link.fget(record)

    def write(record, value):
        count[0] += 1
        link.fset(record, value)

    monkeypatch.setattr(FrameRecord, "previous", property(read, write))
    return count


def _record(video: int, frame: int) -> FrameRecord:
    return FrameRecord(video_name=f"v{video}", frame=frame, time_s=frame / 10)


def test_a_frame_costs_the_same_after_thousands_of_videos_and_state_is_bounded(monkeypatch, tmp_path):
    session = PredictSession(_FakePredictor(window=3), PredictConfig(model=tmp_path, features=False), None, None)
    walks = _walks(monkeypatch)

    def cost(video: int) -> int:
        before = walks[0]
        for frame in range(4):
            session.classify_next(_record(video, frame), events=True)
        return walks[0] - before

    first = cost(0)
    for video in range(1, 3000):
        session.classify_next(_record(video, 0), events=True)
    assert cost(3000) == first
    assert len(session._videos) == session_module.MAX_VIDEOS


def _with_config(trained_hgb, tmp_path: Path, change) -> Path:
    _, run = trained_hgb
    copy = tmp_path / "run"
    copy.mkdir()
    (copy / "model.pt").write_bytes((run / "model.pt").read_bytes())
    config = json.loads((run / "config.json").read_text())
    text = change(config)
    (copy / "config.json").write_text(text if isinstance(text, str) else json.dumps(config))
    return copy


def _recorded(where: str, value):
    def change(config: dict) -> None:
        *path, last = where.split(".")
        node = config
        for step in path:
            node = node[step]
        node[last] = value

    return change


RESTORE = "restore the config.json `handover train` wrote beside this model.pt, or train again"


@pytest.mark.parametrize(
    "change,problem",
    [
        (
            lambda config: "{not json",
            "not valid JSON (line 1, column 2: Expecting property name enclosed in double quotes)",
        ),
        (lambda config: "[1, 2]", "not a run config"),
        (_recorded("kind", "splits"), "not a run config"),
        (
            _recorded("train.representation", "absolute"),
            "train.representation is 'absolute' but model.pt was trained with 'geometry'",
        ),
        (_recorded("train.no_object_rule", False), "train.no_object_rule is False but model.pt was trained with True"),
        (_recorded("train.window", 5), "train.window is 5 but model.pt was trained with 10"),
        (_recorded("decided.window", 5), "decided.window is 5 but model.pt was trained with 10"),
        (_recorded("meta.config.object_classes", 7), "meta.config.object_classes is not a list of class names"),
        (_recorded("meta.config.object_classes", [""]), "meta.config.object_classes is not a list of class names"),
        (_recorded("meta.config.perception_models", 5), "meta.config.perception_models is not a list of model names"),
        (_recorded("meta.config.profile", 7), "meta.config.profile is not a profile name"),
        (_recorded("meta.config.objects", ["hand"]), "meta.config.objects is not an object source's name"),
        (_recorded("meta.config.hands", "yes"), "meta.config.hands is not true or false"),
        (
            _recorded("train.threshold", "high"),
            "field 'train.threshold': Input should be a valid number, unable to parse string as a number",
        ),
    ],
    ids=(
        "not-json not-object other-kind representation no-object-rule window decided-window classes empty-class "
        "models profile objects hands threshold"
    ).split(),
)
def test_a_config_json_that_is_damaged_or_disagrees_is_one_line(cli, trained_hgb, tmp_path, change, problem):
    feats, _ = trained_hgb
    run = _with_config(trained_hgb, tmp_path, change)
    result = cli("predict", feats, "-m", run)
    assert one_error_line(result) == f"error: {run / 'config.json'}: {problem}; {RESTORE}"
    assert result.stdout == ""


def test_a_run_without_config_json_and_an_auto_window_still_predict(cli, trained_hgb, tmp_path):
    feats, run = trained_hgb
    auto = _with_config(trained_hgb, tmp_path, _recorded("train.window", "auto"))
    assert cli("-q", "predict", feats, "-m", auto).exit_code == 0
    (auto / "config.json").unlink()
    assert _lines(cli("-q", "predict", feats, "-m", auto)) == _lines(cli("-q", "predict", feats, "-m", run))


def test_a_config_json_from_before_decided_predicts_the_same(cli, trained_hgb, tmp_path):
    # it records only what was asked: an `auto` there is model.pt's choice, held against nothing else
    feats, run = trained_hgb

    def before(config: dict) -> None:
        del config["decided"]
        config["train"].update(window="auto", smoothing="auto")

    old = _with_config(trained_hgb, tmp_path, before)
    assert _lines(cli("-q", "predict", feats, "-m", old)) == _lines(cli("-q", "predict", feats, "-m", run))


def test_predict_reads_the_runs_config_json_once_for_the_check_and_all_it_takes_from_it(
    trained, cli, tmp_path, monkeypatch
):
    reads = []
    read = session_module.read_json
    monkeypatch.setattr(session_module, "read_json", lambda path, *args: reads.append(path) or read(path, *args))
    result = cli("-q", "predict", trained["store_path"], "-m", trained["run_dir"], "-o", tmp_path / "p.jsonl")
    assert result.exit_code == 0, result.stderr
    assert reads == [trained["run_dir"] / "config.json"]
    reads.clear()
    _predictor, on = session_module.load_model(trained["run_dir"])
    assert (reads, on) == ([trained["run_dir"] / "config.json"], session_module.TrainedOn(["apple"], "accurate", {}))


class _FakePredictor:
    def __init__(self, window: int = 1):
        self.config = SimpleNamespace(threshold=0.5, method="mlp", context=0, window=window)

    def predict_proba(self, records) -> np.ndarray:
        return np.full(len(records), 0.25, dtype=np.float32)
