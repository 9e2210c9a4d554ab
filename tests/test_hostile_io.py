"""Hostile inputs on the input, extraction and storage side (issue 10, items 2, 5, 7, 12, 13): frame identity of
plain folders, images too small for the face detector, foreign or torn resume sidecars, temp files left by
`kill -9`, and OS errors that must name their file."""

from __future__ import annotations

import errno
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from handover_cli.errors import InputError, OutputError
from handover_cli.io import store
from handover_cli.io.frame_sources import plan_frames
from handover_cli.io.store import Sidecar, atomic_open, atomic_write_json, remove_stale_temps, sha256_file
from handover_cli.labels.book import LabelBook
from handover_cli.perception.headpose import HeadPoseEstimator, Hopenet
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    HeadPose,
    KeypointDetection,
    LabelEvent,
    LabelsAudit,
    ModelInfo,
    ObjectDetection,
    load_feature_store,
)
from handover_cli.stages.extract import ExtractConfig, extract, iter_extract
from handover_cli.stages.extract import loop as extract_loop
from handover_cli.stages.extract.resume import sidecar_path
from handover_cli.stages.predict import _store_images
from handover_cli.stages.predict_session import PredictSummary

ROOT = Path(__file__).resolve().parents[1]
CPU = torch.device("cpu")
CONFIG = ExtractConfig(device="cpu", precision="fp32", batch_size=4, workers=0)
ENOSPC_LINE = "cannot write (No space left on device); free some space or choose another location"


def write_png(path: Path, size=(80, 60), shade: int = 40) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, (shade, 0, 0)).save(path)
    return path


class Fake:
    """A perception module answering every image alike; `fail_below` makes it raise on small images."""

    def __init__(self, role: str, answer, fail_below: int = 0):
        self.role, self.answer, self.fail_below = role, answer, fail_below
        self.batches: list[int] = []

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role=self.role, name=f"fake-{self.role}", weights="none")]

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device, precision) -> None:
        pass

    def __call__(self, images: list[np.ndarray]) -> list:
        self.batches.append(len(images))
        if any(min(image.shape[:2]) < self.fail_below for image in images):
            raise ValueError("torch.cat(): expected a non-empty list of Tensors")
        return [self.answer() for _ in images]


def fake_modules(**headpose) -> dict:
    person = KeypointDetection(pred_boxes=[[0.0, 0.0, 9.0, 9.0]], scores=[0.9], pred_keypoints=[[[1.0, 1.0, 1.0]] * 17])
    return {
        "object": Fake("object", ObjectDetection),
        "keypoints": Fake("keypoints", lambda: person),
        "headpose": Fake(
            "headpose", lambda: [HeadPose(yaw=1.0, pitch=2.0, roll=3.0, box=[1.0, 1.0, 5.0, 5.0])], **headpose
        ),
    }


def keys(paths) -> list[str]:
    return list(plan_frames(paths).keys())


# --- item 2: frames of a plain folder are named by file, never by position ------------------------------------


def test_adding_a_file_to_a_plain_folder_moves_no_other_frame_key(tmp_path):
    write_png(tmp_path / "cam" / "a.png")
    write_png(tmp_path / "cam" / "b.png")
    assert keys([tmp_path / "cam"]) == ["cam/a.png", "cam/b.png"]
    write_png(tmp_path / "cam" / "aa.png")
    write_png(tmp_path / "cam" / "b.jpg")  # same stem, other file: its own key
    assert keys([tmp_path / "cam"]) == ["cam/a.png", "cam/aa.png", "cam/b.jpg", "cam/b.png"]


def test_a_numbered_folder_keeps_its_index_keys_when_an_unnumbered_or_repeated_number_file_is_added(tmp_path):
    """Issue 21, row 24: before, one such file switched every key of the folder to file names."""
    for index in (0, 10, 20):
        write_png(tmp_path / "cam" / f"cam_{index:06d}.png")
    assert keys([tmp_path / "cam"]) == ["cam/0", "cam/10", "cam/20"]
    write_png(tmp_path / "cam" / "cover.png")
    write_png(tmp_path / "cam" / "copy_000010.png")  # repeats 10: cam_000010.png is named like the folder
    write_png(tmp_path / "cam" / "cam_000010.jpg")  # so is this one, but not in its suffix
    assert keys([tmp_path / "cam"]) == [
        "cam/0", "cam/10", "cam/20", "cam/cam_000010.jpg", "cam/copy_000010.png", "cam/cover.png",
    ]  # fmt: skip


def test_labels_of_a_numbered_folder_stay_on_their_images_when_files_are_added(tmp_path, cli):
    """The folder's journal, and a store's through a re-extraction: no label detached, no notice of one."""
    folder = tmp_path / "frames"
    for index in (1, 2, 3):
        write_png(folder / "cam" / f"cam_{index:06d}.png", shade=index)
    assert cli("label", folder, "--video", "cam=1").exit_code == 0
    store = tmp_path / "feats.json"
    extract([folder], store, CONFIG, modules=fake_modules())
    assert cli("label", store, "--ranges", "cam:1-2=0").exit_code == 0
    write_png(folder / "cam" / "notes.png", shade=9)
    write_png(folder / "cam" / "take2_000002.png", shade=8)
    notices = []
    book = LabelBook.open(folder, notice=notices.append)
    assert {entry.image: entry.label for entry in book.entries} == {
        "cam/cam_000001.png": 1, "cam/cam_000002.png": 1, "cam/cam_000003.png": 1, "cam/notes.png": None,
        "cam/take2_000002.png": None,
    }  # fmt: skip
    assert not [notice for notice in notices if "labels are for frames not in" in notice]
    extract([folder], store, CONFIG, overwrite=True, modules=fake_modules())
    labels = {Path(r.file).name: r.label for r in load_feature_store(store).frames}
    assert labels == {
        "cam_000001.png": 0, "cam_000002.png": 0, "cam_000003.png": None, "notes.png": None,
        "take2_000002.png": None,
    }  # fmt: skip


def test_a_folder_label_stays_on_its_image_when_a_file_is_added(tmp_path, cli):
    folder = tmp_path / "frames"
    write_png(folder / "cam" / "a.png")
    write_png(folder / "cam" / "b.png")
    (tmp_path / "labels.csv").write_text("frame,label\nb.png,1\n")
    assert cli("label", folder, "--csv", tmp_path / "labels.csv").exit_code == 0
    write_png(folder / "cam" / "aa.png")
    book = LabelBook.open(folder)
    assert {entry.image: entry.label for entry in book.entries} == {
        "cam/a.png": None,
        "cam/aa.png": None,
        "cam/b.png": 1,
    }


def test_a_positional_key_of_an_old_folder_journal_lands_on_no_unnumbered_image(tmp_path):
    """Versions before named keys keyed a group that was not all uniquely numbered by position (cam/1 = b.png
    here). Unnumbered files never get a number as their key, so such a label lands on none of them."""
    folder = tmp_path / "frames"
    for name in ("a.png", "b.png", "c.png"):  # old keys: cam/0 = a.png, cam/1 = b.png, cam/2 = c.png
        write_png(folder / "cam" / name)
    event = LabelEvent(key="cam/1", label=1, previous=None, source="csv:x:2", user="u")
    atomic_write_json(folder / "labels.json", LabelsAudit(store=".", events=[event]))
    notices = []
    book = LabelBook.open(folder, notice=notices.append)
    assert {entry.key: entry.label for entry in book.entries} == {
        "cam/a.png": None,
        "cam/b.png": None,
        "cam/c.png": None,
    }
    assert notices[-1] == (
        f"{folder / 'labels.json'}: 1 of its labels are for frames not in frames (e.g. cam/1); they stay in the journal"
    )


def test_a_named_key_of_a_file_now_keyed_by_its_number_is_read_as_that_frame(tmp_path):
    """Journals written while one unnumbered file made the whole folder named (cam/cam_000002.png)."""
    folder = tmp_path / "frames"
    for index in (1, 2):
        write_png(folder / "cam" / f"cam_{index:06d}.png")
    write_png(folder / "cam" / "cover.png")
    events = [
        LabelEvent(key=key, label=label, previous=None, source="video", user="u")
        for key, label in (("cam/cam_000002.png", 1), ("cam/cover.png", 0))
    ]
    atomic_write_json(folder / "labels.json", LabelsAudit(store=".", events=events))
    book = LabelBook.open(folder)
    assert book.labels == {"cam/1": None, "cam/2": 1, "cam/cover.png": 0}


def old_store(tmp_path: Path, file: str | None, sha256: str) -> Path:
    """A store as versions before named keys wrote it: no `name`, the key is the index."""
    record = FrameRecord(video_name="cam", frame=1, file=file, sha256=sha256, width=80, height=60, label=1)
    data = json.loads(FeatureStore(frames=[record]).model_dump_json())
    del data["frames"][0]["name"]
    path = tmp_path / "store" / "feats.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


def test_an_old_store_keeps_its_positional_keys_and_labels(tmp_path):
    image = write_png(tmp_path / "frames" / "cam" / "b.png")
    path = old_store(tmp_path, "../frames/cam/b.png", sha256_file(image))
    write_png(tmp_path / "frames" / "cam" / "a.png")  # would have shifted b.png to cam/1 -> cam/2 before
    assert [(r.key, r.label) for r in load_feature_store(path).frames] == [("cam/1", 1)]
    book = LabelBook.open(path, frames=tmp_path / "frames")
    assert [(e.key, e.image, e.label) for e in book.entries] == [("cam/1", "cam/b.png", 1)]


def test_a_store_key_whose_folder_image_has_another_hash_is_refused(tmp_path):
    for index in (0, 1):
        write_png(tmp_path / "frames" / "cam" / f"cam_{index:06d}.png", shade=index)
    path = old_store(tmp_path, None, "0" * 64)  # no file: the image is found by key, cam/1
    with pytest.raises(InputError) as caught:
        LabelBook.open(path, frames=tmp_path / "frames")
    assert str(caught.value) == (
        f"{tmp_path / 'frames' / 'cam' / 'cam_000001.png'}: is not the image of frame cam/1 in the store "
        "(its sha256 differs); give the frames folder the store was extracted from, or re-extract it"
    )


def test_predict_refuses_to_draw_a_store_frame_on_an_image_with_another_hash(tmp_path):
    image = write_png(tmp_path / "cam" / "b.png")
    record = FrameRecord(video_name="cam", frame=0, name="b.png", file="cam/b.png", sha256="0" * 64)
    with pytest.raises(InputError) as caught:
        list(_store_images([record], [image], PredictSummary()))
    assert str(caught.value) == (
        f"{image}: is not the image of frame cam/b.png in the store (its sha256 differs); "
        "restore the frames the store was extracted from, or re-extract it"
    )


# --- item 5: an image too small for a model is one frame's status, not the end of the run ----------------------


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
    modules = {**fake_modules(), "headpose": LoadedModule(real_face_detector)}
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, modules=modules)
    assert (summary.frames, summary.ok, summary.failed, summary.no_face) == (4, 4, 0, 4)
    streamed = [record.status for record, _ in iter_extract([folder], CONFIG, modules=modules, base_dir=tmp_path)]
    assert streamed == ["ok"] * 4  # what predict runs


def test_a_model_failing_on_one_image_fails_that_frame_only(tmp_path):
    folder = tmp_path / "frames" / "cam"
    for index, size in enumerate([(80, 60), (16, 16), (80, 60)]):
        write_png(folder / f"cam_{index:06d}.png", size=size)
    modules = fake_modules(fail_below=20)
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, modules=modules)
    assert (summary.frames, summary.ok, summary.failed) == (3, 2, 1)
    assert [r.status for r in load_feature_store(tmp_path / "feats.json").frames] == [
        "ok",
        "error: headpose failed (ValueError: torch.cat(): expected a non-empty list of Tensors)",
        "ok",
    ]
    assert modules["headpose"].batches == [3, 1, 1, 1]  # the batch, then each image alone


# --- item 7: a sidecar line that is not a whole JSON object ------------------------------------------------------


class StopsAfterOneBatch(Fake):
    def __call__(self, images):
        if self.batches:
            raise KeyboardInterrupt
        return super().__call__(images)


def interrupted(tmp_path: Path) -> tuple[Path, Path]:
    """Frames and the sidecar of a run stopped (Ctrl-C) after its first batch of two."""
    for index in range(4):
        write_png(tmp_path / "frames" / "cam" / f"cam_{index:06d}.png", shade=index)
    output = tmp_path / "feats.json"
    modules = {**fake_modules(), "object": StopsAfterOneBatch("object", ObjectDetection)}
    with pytest.raises(KeyboardInterrupt):
        extract([tmp_path / "frames"], output, CONFIG.model_copy(update={"batch_size": 2}), modules=modules)
    return output, sidecar_path(output)


@pytest.mark.parametrize("tail", [b"[1, 2]\n", b'"str"\n', b"\xff\xfe{}\n", b"null\n", b'{"record": 1'])
def test_a_bad_sidecar_tail_is_dropped_and_redone(tmp_path, tail):
    output, partial = interrupted(tmp_path)
    whole = partial.read_bytes()
    assert whole.count(b"\n") == 3  # header + two records
    partial.write_bytes(whole + tail + b'{"record": "after the bad line"}\n')
    assert len(Sidecar(partial).read()) == 3
    modules = fake_modules()
    summary = extract([tmp_path / "frames"], output, CONFIG, modules=modules)
    assert (summary.frames, summary.ok, summary.resumed) == (4, 4, 2)
    assert modules["object"].batches == [2]
    assert not partial.exists()


@pytest.mark.parametrize("first", [b"[]\n", b'"str"\n', b"\xff\n", b"not json\n"])
def test_a_sidecar_whose_first_line_is_not_an_object_is_foreign(tmp_path, first):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    partial = sidecar_path(tmp_path / "feats.json")
    partial.write_bytes(first + b'{"record": {}}\n')
    with pytest.raises(OutputError) as caught:
        extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, modules=fake_modules())
    assert str(caught.value) == (
        f"{partial}: line 1 is not a JSON object, so this is not a resume file; remove it or pass --overwrite"
    )
    assert partial.read_bytes() == first + b'{"record": {}}\n'  # left as it was
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, overwrite=True, modules=fake_modules())
    assert summary.ok == 1


def test_a_cut_first_line_is_a_torn_header_and_the_run_starts_afresh(tmp_path):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    partial = sidecar_path(tmp_path / "feats.json")
    partial.write_bytes(b'{"kind": "extract_sid')
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", CONFIG, modules=fake_modules())
    assert (summary.ok, summary.resumed) == (1, 0)


# --- item 12: temp files of killed writes are cleaned on the next write of the same file -------------------------


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_kill_9_during_an_atomic_write_leaves_a_temp_the_next_write_removes(tmp_path):
    target = tmp_path / "feats.json"
    code = (
        "import os, sys; from pathlib import Path; from handover_cli.io.store import atomic_open\n"
        "with atomic_open(Path(sys.argv[1])) as handle:\n"
        "    handle.write(b'half'); handle.flush(); os._exit(137)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    assert subprocess.run([sys.executable, "-c", code, str(target)], env=env).returncode == 137
    (left,) = [p.name for p in tmp_path.iterdir()]
    assert left.startswith(".feats.json.") and left.endswith(".tmp")
    atomic_write_json(target, {"whole": True})
    assert [p.name for p in tmp_path.iterdir()] == ["feats.json"]


def test_only_abandoned_temps_of_the_same_target_are_removed(tmp_path):
    dead, live = dead_pid(), os.getpid()
    names = {
        "dead": f".feats.json.{dead}-abcd1234.tmp",
        "live": f".feats.json.{live}-abcd1234.tmp",
        "old_unnamed": ".feats.json.abcd1234.tmp",
        "new_unnamed": ".feats.json.efgh5678.tmp",
        "other_target": f".feats.json.partial.jsonl.{dead}-abcd1234.tmp",
        "not_a_temp": f".feats.json.{dead}-abcd1234.tmp.keep",
    }
    for name in names.values():
        (tmp_path / name).write_text("x")
    hours_ago = (tmp_path / names["old_unnamed"]).stat().st_mtime - 2 * store.STALE_UNNAMED_TEMP_S
    os.utime(tmp_path / names["old_unnamed"], (hours_ago, hours_ago))
    removed = remove_stale_temps(tmp_path / "feats.json")
    assert sorted(p.name for p in removed) == sorted([names["dead"], names["old_unnamed"]])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        names[k] for k in ("live", "new_unnamed", "other_target", "not_a_temp")
    )


# --- item 13: an OS error while writing names the file -----------------------------------------------------------


def enospc(*args):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_during_extract_is_one_line_naming_the_file(tmp_path, cli, monkeypatch):
    write_png(tmp_path / "frames" / "cam" / "cam_000000.png")
    monkeypatch.setattr(extract_loop, "default_modules", lambda config: fake_modules())
    monkeypatch.setattr(store.os, "fsync", enospc)
    output = tmp_path / "feats.json"
    result = cli("extract", tmp_path / "frames", "-o", output, "--device", "cpu", "--precision", "fp32")
    assert result.exit_code == 1
    assert result.stderr == f"error: {sidecar_path(output)}: {ENOSPC_LINE}\n"


class FullFile(io.FileIO):
    """A temp file on a full disk: every write fails as the kernel says, naming no file."""

    def write(self, data):
        enospc()


@pytest.mark.parametrize("mode", ["wb", "w"])
def test_a_write_into_a_full_disk_names_the_target_and_leaves_no_temp(tmp_path, monkeypatch, mode):
    def full(fd, mode, **options):
        raw = FullFile(fd, "w")
        return raw if "b" in mode else io.TextIOWrapper(io.BufferedWriter(raw), **options)

    monkeypatch.setattr(store.os, "fdopen", full)
    target = tmp_path / "p.jsonl"
    with pytest.raises(OutputError) as caught, atomic_open(target, mode) as handle:
        handle.write(("x" if mode == "w" else b"x") * 100_000)
    assert str(caught.value) == f"{target}: {ENOSPC_LINE}"
    assert list(tmp_path.iterdir()) == []
