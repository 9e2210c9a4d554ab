from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from fake_perception import CONFIG, SERIAL, FlatModule, fake_modules, flat_modules, frames_of, make_frames, write_png
from helpers import ENOSPC_LINE, enospc
from PIL import Image

from handover_cli.devices import resolve_device
from handover_cli.errors import InputError, MissingWeightsError, OutputError
from handover_cli.io import images, store
from handover_cli.io.store import Sidecar
from handover_cli.perception import loop as extract_loop
from handover_cli.perception.headpose import HeadPoseEstimator, Hopenet
from handover_cli.schemas import (
    ModelInfo,
    ObjectDetection,
    load_feature_store,
)
from handover_cli.stages.extract import ExtractConfig, extract, iter_extract
from handover_cli.stages.extract.resume import sidecar_path

ROOT = Path(__file__).resolve().parents[1]
CPU = torch.device("cpu")


# --- what goes into the store ---------------------------------------------------------------------


def test_selection_and_records_in_the_store(tmp_path):
    frames_dir = make_frames(tmp_path, shades=(10, 0))
    modules = fake_modules()
    summary = extract([frames_dir], tmp_path / "feats.json", CONFIG, modules=modules)
    store = load_feature_store(tmp_path / "feats.json")
    first, black = store.frames
    assert (first.key, first.file, first.width, first.height, first.status) == (
        "clip/0",
        "frames/clip/clip_000000.png",
        80,
        60,
        "ok",
    )
    assert first.object_detection.selected == 1  # the largest box, not the highest score
    assert first.object_detection.pred_boxes[1] == [1.0, 1.0, 16.0, 6.0]
    assert first.keypoint_detection.selected == 1
    assert first.keypoint_detection.pred_keypoints[1][0] == [40.0, 5.0, 0.9]
    # The larger face lies outside the selected person's head region; the one on the person is chosen.
    assert first.head_pose_estimation.selected == 1
    assert first.head_pose_estimation.predictions[1].yaw == 10.0
    assert black.keypoint_detection.selected is None
    assert black.head_pose_estimation.selected == 0  # no person: the largest face
    assert summary.model_dump(exclude={"seconds", "frames_per_s"}) == {
        "output": str(tmp_path / "feats.json"),
        "frames": 2,
        "ok": 2,
        "failed": 0,
        "no_person": 1,
        "no_object": 0,
        "no_face": 0,
        "resumed": 0,
        "skipped_files": 0,
        "device": "cpu",
        "precision": "fp32",
    }
    assert [m.loaded for m in modules.values()] == [(torch.device("cpu"), "fp32")] * 3
    assert [m.name for m in store.meta.models] == ["fake-object", "fake-keypoints", "fake-headpose"]
    assert store.meta.object_classes == ["apple"]
    assert store.meta.config["object_score"] == 0.85
    assert store.meta.config["batch_size"] == 2
    assert store.meta.config["resolved_precision"] == "fp32"
    assert [i.path for i in store.meta.inputs] == [str(frames_dir)]
    assert not sidecar_path(tmp_path / "feats.json").exists()


def test_frames_go_through_the_models_in_fixed_batches(tmp_path):
    modules = fake_modules()
    extract([make_frames(tmp_path)], tmp_path / "new" / "feats.json", CONFIG, modules=modules)
    assert [m.calls for m in modules.values()] == [[2, 2, 1]] * 3
    assert load_feature_store(tmp_path / "new" / "feats.json").frames[0].file == "../frames/clip/clip_000000.png"


def test_iter_extract_streams_records_and_images(tmp_path):
    frames_dir = make_frames(tmp_path, shades=(10, 20, 30))
    out = list(iter_extract([frames_dir], CONFIG, modules=fake_modules(), base_dir=frames_dir))
    assert [record.file for record, _ in out] == [f"clip/clip_{i:06d}.png" for i in range(3)]
    assert [int(image[0, 0, 0]) for _, image in out] == [10, 20, 30]
    assert [record.object_detection.selected for record, _ in out] == [1, 1, 1]


def test_reduced_decoding_is_scaled_back_to_original_pixels(tmp_path, monkeypatch):
    monkeypatch.setattr(images, "DECODE_MAX_SIDE", 40)
    frames_dir = make_frames(tmp_path, shades=(10,), size=(80, 60))
    ((record, image),) = iter_extract([frames_dir], CONFIG, modules=fake_modules(), base_dir=tmp_path)
    assert image.shape == (30, 40, 3)
    assert (record.width, record.height) == (80, 60)
    assert record.object_detection.pred_boxes[0] == [0.0, 0.0, 8.0, 8.0]
    assert record.keypoint_detection.pred_keypoints[1][0] == [80.0, 10.0, 0.9]
    assert record.head_pose_estimation.predictions[1].box == [76.0, 6.0, 88.0, 18.0]


# --- bad inputs -----------------------------------------------------------------------------------


def test_bad_files_become_error_records_and_are_counted(tmp_path):
    frames_dir = make_frames(tmp_path, shades=(10, 20))
    clip = frames_dir / "clip"
    (clip / "clip_000002.png").write_bytes(b"")
    (clip / "clip_000003.jpg").write_bytes(b"\xff\xd8\xff\xe0 garbage")
    (clip / "clip_000004.png").write_bytes((clip / "clip_000000.png").read_bytes()[:60])
    (clip / "notes.txt").write_text("not a frame")
    modules = fake_modules()
    summary = extract([frames_dir], tmp_path / "feats.json", CONFIG, modules=modules)
    statuses = [record.status for record in load_feature_store(tmp_path / "feats.json").frames]
    assert statuses[:3] == ["ok", "ok", "error: empty file (0 bytes)"]
    assert statuses[3].startswith("error: cannot decode image (")
    assert statuses[4].startswith("error: cannot decode image (")
    assert (summary.frames, summary.ok, summary.failed, summary.skipped_files) == (5, 2, 3, 1)
    assert modules["object"].calls == [2]


def test_no_decodable_frame_is_an_error_and_writes_nothing(tmp_path):
    clip = tmp_path / "frames" / "clip"
    clip.mkdir(parents=True)
    (clip / "clip_000000.png").write_bytes(b"")
    (clip / "clip_000001.png").write_bytes(b"junk")
    with pytest.raises(InputError) as err:
        extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, modules=fake_modules())
    assert str(err.value) == (
        "none of the 2 frames could be decoded (e.g. frames/clip/clip_000000.png: error: empty file (0 bytes))"
    )
    assert not (tmp_path / "feats.json").exists()
    assert not sidecar_path(tmp_path / "feats.json").exists()


def test_missing_weights_are_reported_all_at_once_before_any_model_loads(tmp_path):
    frames = make_frames(tmp_path, shades=(10,))
    modules = fake_modules(missing=("a.pth is missing: copy it to /x/a.pth",))
    modules["headpose"].missing = ["h.pkl is missing: copy it to /y/h.pkl"]
    with pytest.raises(MissingWeightsError) as err:
        extract([frames], tmp_path / "feats.json", CONFIG, modules=modules)
    assert err.value.lines == ["a.pth is missing: copy it to /x/a.pth", "h.pkl is missing: copy it to /y/h.pkl"]
    assert not (tmp_path / "feats.json").exists()
    assert modules["object"].loaded is None


def test_a_missing_input_is_reported_before_missing_weights(tmp_path, cli):
    missing = tmp_path / "nope"  # and TORCH_HOME holds no weights (conftest)
    result = cli("extract", missing, "-o", tmp_path / "x.json")
    assert (result.exit_code, result.stderr) == (1, f"error: {missing}: no such file or folder\n")
    assert list(tmp_path.iterdir()) == []


def test_cli_missing_weights_exit_code_and_lines(tmp_path, cli):
    make_frames(tmp_path, shades=(10,))
    expected = [line for m in extract_loop.default_modules(ExtractConfig()).values() for line in m.missing_weights()]
    result = cli("extract", tmp_path / "frames", "-o", tmp_path / "feats.json")
    assert result.exit_code == 3
    assert expected and result.stderr.splitlines() == [f"error: {line}" for line in expected]
    assert not (tmp_path / "feats.json").exists()


def test_cli_runs_and_prints_one_json_line(tmp_path, cli, monkeypatch):
    monkeypatch.setattr(extract_loop, "default_modules", lambda config: fake_modules())
    make_frames(tmp_path, shades=(10, 20, 30))
    args = ("extract", tmp_path / "frames", "-o", tmp_path / "feats.json", "--device", "cpu", "--precision", "fp32")
    result = cli("-q", *args, "--object-score", "0.5", "--batch-size", "2")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert (summary["frames"], summary["ok"], summary["precision"]) == (3, 3, "fp32")
    assert load_feature_store(tmp_path / "feats.json").meta.config["object_score"] == 0.5
    again = cli(*args)
    assert again.exit_code == 1
    assert again.stderr == f"error: {tmp_path / 'feats.json'}: exists; pass --overwrite to replace it\n"
    assert cli(*args, "--overwrite").exit_code == 0


def test_cli_rejects_bad_option_values(tmp_path, cli):
    make_frames(tmp_path, shades=(10,))
    result = cli("extract", tmp_path / "frames", "-o", tmp_path / "f.json", "--object-score", "1.5")
    assert result.exit_code == 1
    assert result.stderr == "error: --object-score 1.5: must be in [0, 1]\n"


# --- resuming -------------------------------------------------------------------------------------


def test_interrupted_run_resumes_to_the_same_store(tmp_path):
    frames_dir = make_frames(tmp_path)
    extract([frames_dir], tmp_path / "whole.json", CONFIG, modules=fake_modules())
    output = tmp_path / "feats.json"
    with pytest.raises(KeyboardInterrupt):
        extract([frames_dir], output, CONFIG, modules=fake_modules(stop_after=2))
    assert not output.exists()
    assert len(sidecar_path(output).read_text().splitlines()) == 1 + 2  # header + the finished batch
    resumed = fake_modules()
    summary = extract([frames_dir], output, CONFIG.model_copy(update={"batch_size": 3}), modules=resumed)
    assert resumed["object"].calls == [3]
    assert (summary.resumed, summary.frames) == (2, 5)
    assert frames_of(output) == frames_of(tmp_path / "whole.json")
    assert not sidecar_path(output).exists()


def test_kill_9_loses_at_most_the_batch_in_flight(tmp_path):
    frames_dir = make_frames(tmp_path)
    output = tmp_path / "feats.json"
    script = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import fake_perception\n"
        f"fake_perception.run_until_killed({str(frames_dir)!r}, {str(output)!r}, 4)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, timeout=120)
    assert done.returncode == 137, done.stderr.decode()
    assert not output.exists()
    resumed = fake_modules()
    extract([frames_dir], output, CONFIG, modules=resumed)
    assert resumed["object"].calls == [1]
    extract([frames_dir], tmp_path / "whole.json", CONFIG, modules=fake_modules())
    assert frames_of(output) == frames_of(tmp_path / "whole.json")


def test_a_torn_sidecar_line_is_redone(tmp_path):
    frames_dir = make_frames(tmp_path)
    output = tmp_path / "feats.json"
    with pytest.raises(KeyboardInterrupt):
        extract([frames_dir], output, CONFIG, modules=fake_modules(stop_after=4))
    text = sidecar_path(output).read_text()
    sidecar_path(output).write_text(text[: len(text) - 20])
    resumed = fake_modules()
    extract([frames_dir], output, CONFIG, modules=resumed)
    assert sum(resumed["object"].calls) == 2  # the torn record and the frame never reached
    extract([frames_dir], tmp_path / "whole.json", CONFIG, modules=fake_modules())
    assert frames_of(output) == frames_of(tmp_path / "whole.json")


def test_changed_settings_are_refused_until_overwrite(tmp_path):
    frames_dir = make_frames(tmp_path)
    output = tmp_path / "feats.json"
    with pytest.raises(KeyboardInterrupt):
        extract([frames_dir], output, CONFIG, modules=fake_modules(stop_after=2))
    changed = CONFIG.model_copy(update={"object_score": 0.5})
    with pytest.raises(InputError) as err:
        extract([frames_dir], output, changed, modules=fake_modules())
    assert str(err.value) == (
        f"{sidecar_path(output)}: an interrupted run with other settings (object_score: 0.85 -> 0.5); "
        "re-run with its options to resume, or pass --overwrite to start afresh"
    )
    fresh = fake_modules()
    extract([frames_dir], output, changed, modules=fresh, overwrite=True)
    assert sum(fresh["object"].calls) == 5
    assert load_feature_store(output).meta.config["object_score"] == 0.5


def test_a_changed_file_is_run_again(tmp_path):
    frames_dir = make_frames(tmp_path)
    output = tmp_path / "feats.json"
    with pytest.raises(KeyboardInterrupt):
        extract([frames_dir], output, CONFIG, modules=fake_modules(stop_after=2))
    Image.new("RGB", (80, 60), (99, 0, 0)).save(frames_dir / "clip" / "clip_000000.png")
    resumed = fake_modules()
    extract([frames_dir], output, CONFIG, modules=resumed)
    assert sum(resumed["object"].calls) == 4
    assert load_feature_store(output).frames[0].head_pose_estimation.predictions[1].yaw == 99.0


def test_existing_output_is_kept_without_overwrite(tmp_path):
    (tmp_path / "feats.json").write_text("{}")
    with pytest.raises(OutputError) as err:
        extract([make_frames(tmp_path)], tmp_path / "feats.json", CONFIG, modules=fake_modules())
    assert str(err.value) == f"{tmp_path / 'feats.json'}: exists; pass --overwrite to replace it"
    assert (tmp_path / "feats.json").read_text() == "{}"


# --- device and precision -------------------------------------------------------------------------


def test_device_auto_and_unavailable(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(InputError) as err:
        resolve_device("cuda")
    assert str(err.value) == "--device cuda: no CUDA device is available to torch; use --device cpu (or auto)"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")


# --- the real modules on stand-in weights ---------------------------------------------------------


def test_real_modules_on_standin_weights(tmp_path, standin_torch_home):
    frames_dir = make_frames(tmp_path, shades=(10, 200), size=(64, 48))
    config = ExtractConfig(device="cpu", precision="fp32", batch_size=2, workers=1, min_size=64, max_size=96)
    summary = extract([frames_dir], tmp_path / "feats.json", config)
    store = load_feature_store(tmp_path / "feats.json")
    assert (summary.frames, summary.ok) == (2, 2)
    assert {m.role for m in store.meta.models} == {"object", "keypoints", "face", "headpose"}


# --- images too small for a model, and resume files that are not whole ------------------------------------------------


class LoadedModule:
    """An already loaded module as extraction takes it (nothing to look up or load)."""

    def __init__(self, module):
        self.module, self.role = module, module.role

    def models(self) -> list[ModelInfo]:
        return self.module.models()

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device, precision) -> None:
        pass

    def __call__(self, images):
        return self.module(images)


@pytest.fixture(scope="module")
def real_face_detector() -> HeadPoseEstimator:
    """The real MTCNN (facenet-pytorch ships its weights) with an untrained Hopenet: no face is found in the
    flat test images, so Hopenet's weights never matter."""
    from facenet_pytorch import MTCNN

    estimator = HeadPoseEstimator()
    estimator.attach(MTCNN(keep_all=True, device=CPU), Hopenet(), CPU, "fp32")
    return estimator


def test_the_face_detector_finds_no_face_in_images_smaller_than_its_smallest_face(real_face_detector):
    images = [np.zeros((h, w, 3), np.uint8) for h, w in ((1, 1), (16, 16), (19, 300), (60, 80))]
    assert real_face_detector(images) == [[], [], [], []]


def test_extract_and_the_stream_predict_runs_go_on_past_tiny_images(tmp_path, real_face_detector):
    folder = tmp_path / "frames" / "cam"
    for index, size in enumerate([(80, 60), (16, 16), (1, 1), (80, 60)]):
        write_png(folder / f"cam_{index:06d}.png", size=size)
    modules = {**flat_modules(), "headpose": LoadedModule(real_face_detector)}
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", SERIAL, modules=modules)
    assert (summary.frames, summary.ok, summary.failed, summary.no_face) == (4, 4, 0, 4)
    streamed = [record.status for record, _ in iter_extract([folder], SERIAL, modules=modules, base_dir=tmp_path)]
    assert streamed == ["ok"] * 4  # what predict runs


def test_a_model_failing_on_one_image_fails_that_frame_only(tmp_path):
    folder = tmp_path / "frames" / "cam"
    for index, size in enumerate([(80, 60), (16, 16), (80, 60)]):
        write_png(folder / f"cam_{index:06d}.png", size=size)
    modules = flat_modules(fail_below=20)
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", SERIAL, modules=modules)
    assert (summary.frames, summary.ok, summary.failed) == (3, 2, 1)
    assert [r.status for r in load_feature_store(tmp_path / "feats.json").frames] == [
        "ok",
        "error: headpose failed (ValueError: torch.cat(): expected a non-empty list of Tensors)",
        "ok",
    ]
    assert modules["headpose"].batches == [3, 1, 1, 1]  # the batch, then each image alone


class StopsAfterOneBatch(FlatModule):
    def __call__(self, images):
        if self.batches:
            raise KeyboardInterrupt
        return super().__call__(images)


def interrupted(tmp_path: Path) -> tuple[Path, Path]:
    """Frames and the sidecar of a run stopped (Ctrl-C) after its first batch of two."""
    for index in range(4):
        write_png(tmp_path / "frames" / "cam" / f"cam_{index:06d}.png", shade=index)
    output = tmp_path / "feats.json"
    modules = {**flat_modules(), "object": StopsAfterOneBatch("object", ObjectDetection)}
    with pytest.raises(KeyboardInterrupt):
        extract([tmp_path / "frames"], output, SERIAL.model_copy(update={"batch_size": 2}), modules=modules)
    return output, sidecar_path(output)


@pytest.mark.parametrize("tail", [b"[1, 2]\n", b'"str"\n', b"\xff\xfe{}\n", b"null\n", b'{"record": 1'])
def test_a_bad_sidecar_tail_is_dropped_and_redone(tmp_path, tail):
    output, partial = interrupted(tmp_path)
    whole = partial.read_bytes()
    assert whole.count(b"\n") == 3  # header + two records
    partial.write_bytes(whole + tail + b'{"record": "after the bad line"}\n')
    assert len(Sidecar(partial).read()) == 3
    modules = flat_modules()
    summary = extract([tmp_path / "frames"], output, SERIAL, modules=modules)
    assert (summary.frames, summary.ok, summary.resumed) == (4, 4, 2)
    assert modules["object"].batches == [2]
    assert not partial.exists()


@pytest.mark.parametrize("first", [b"[]\n", b'"str"\n', b"\xff\n", b"not json\n"])
def test_a_sidecar_whose_first_line_is_not_an_object_is_foreign(tmp_path, first):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    partial = sidecar_path(tmp_path / "feats.json")
    partial.write_bytes(first + b'{"record": {}}\n')
    with pytest.raises(OutputError) as caught:
        extract([tmp_path / "frames"], tmp_path / "feats.json", SERIAL, modules=flat_modules())
    assert str(caught.value) == (
        f"{partial}: line 1 is not a JSON object, so this is not a resume file; remove it or pass --overwrite"
    )
    assert partial.read_bytes() == first + b'{"record": {}}\n'  # left as it was
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", SERIAL, overwrite=True, modules=flat_modules())
    assert summary.ok == 1


def test_a_cut_first_line_is_a_torn_header_and_the_run_starts_afresh(tmp_path):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    partial = sidecar_path(tmp_path / "feats.json")
    partial.write_bytes(b'{"kind": "extract_sid')
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", SERIAL, modules=flat_modules())
    assert (summary.ok, summary.resumed) == (1, 0)


def test_a_full_disk_during_extract_is_one_line_naming_the_file(tmp_path, cli, monkeypatch):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    monkeypatch.setattr(extract_loop, "default_modules", lambda config: flat_modules())
    monkeypatch.setattr(store.os, "fsync", enospc)
    output = tmp_path / "feats.json"
    result = cli("extract", tmp_path / "frames", "-o", output, "--device", "cpu", "--precision", "fp32")
    assert result.exit_code == 1
    assert result.stderr == f"error: {sidecar_path(output)}: {ENOSPC_LINE}\n"
