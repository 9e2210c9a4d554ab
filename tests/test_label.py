"""`handover label` from files and options: matching by key, exact problem lines, all-or-nothing writes, the
audit trail and its crash ordering, and which journal is a store's."""

from __future__ import annotations

import functools
import inspect
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from fake_perception import CONFIG, SERIAL, fake_modules, flat_modules, make_frames, write_png
from helpers import DIGITS, VIDEOS, Served, audit_of, make_dataset, stored_labels, unlabelled, write_csv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image
from rich.console import Console

from handover_cli.config import LabelOptions, PredictConfig
from handover_cli.console import QUIET, Reporter
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import InputError, OutputError
from handover_cli.io.store import atomic_write_json, lock_path, sha256_file
from handover_cli.labels import book as label_book
from handover_cli.labels.assignments import plan_labels, ranges_layer
from handover_cli.labels.book import Assignment, FrameEntry, LabelBook, journal_path, open_store
from handover_cli.labels.journal import reconcile, replay
from handover_cli.labels.names import MAX_FRAME_DIGITS
from handover_cli.learning.option_values import make_config
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    LabelEvent,
    LabelsAudit,
    load_feature_store,
)
from handover_cli.stages.extract import extract, merge_stores
from handover_cli.stages.label import run_label
from handover_cli.stages.predict import predict
from handover_cli.stages.render_skeleton import render_skeleton_images
from handover_cli.stages.train import train


def flat(text: str) -> str:
    """Notices as one line each way rich wraps them."""
    return " ".join(text.split())


def test_csv_matches_keys_and_file_names_and_journals_each_change(cli, tmp_path, feats):
    csv = write_csv(
        tmp_path, "frame,label\ncam1/0,1\ncam1_000010.jpg,0\nframes/cam2/cam2_000020.jpg,1\ncam2/000010,0\n"
    )
    result = cli("label", feats, "--csv", csv, "--user", "ana")
    assert result.exit_code == 0, result.stderr
    assert result.stdout == ""
    assert stored_labels(feats) == unlabelled(cam1_0=1, cam1_10=0, cam2_20=1, cam2_10=0)
    events = audit_of(feats).events
    assert [(e.key, e.label, e.previous, e.source, e.user) for e in events] == [
        ("cam1/0", 1, None, f"csv:{csv}:2", "ana"),
        ("cam1/10", 0, None, f"csv:{csv}:3", "ana"),
        ("cam2/20", 1, None, f"csv:{csv}:4", "ana"),
        ("cam2/10", 0, None, f"csv:{csv}:5", "ana"),
    ]
    assert audit_of(feats).store == "feats.json"
    assert f"{feats}: 4 labels changed, 0 already so" in flat(result.stderr)

    again = cli("label", feats, "--csv", csv)
    assert again.exit_code == 0
    assert "0 labels changed, 4 already so" in flat(again.stderr)
    assert len(audit_of(feats).events) == 4


def test_the_closing_line_counts_one_label_and_one_event_in_the_singular(cli, feats):
    result = cli("label", feats, "--ranges", "cam1:0-0=1")
    assert result.exit_code == 0, result.stderr
    assert result.stderr == (f"{feats}: 1 label changed, 0 already so; audit trail {feats}.labels.json (1 event)\n")


BAD_CSV = "frame,label\ncam1/0,1\ncam9/0,1\ncam1/10,2\ncam1/0,1\ncam1/20,1\ncam1/20,0\ncam1/30\n"


def test_csv_problems_are_reported_with_line_numbers_and_nothing_is_written(cli, tmp_path, feats):
    csv = write_csv(tmp_path, BAD_CSV)
    before = feats.read_bytes()
    result = cli("label", feats, "--csv", csv)
    assert result.exit_code == 1
    assert result.stderr.splitlines() == [
        f"error: {csv}:3: unknown frame 'cam9/0' (not in feats.json)",
        f"error: {csv}:4: label '2' is not 0 or 1",
        f"error: {csv}:5: duplicate of line 2 (cam1/0)",
        f"error: {csv}:7: conflicts with line 6 on cam1/20: 0 here, 1 there; neither applies",
        f"error: {csv}:8: expected 2 columns like the first row, got 1",
        "error: nothing written: 5 problems; fix them, or add --partial to apply the other 1 label",
    ]
    assert feats.read_bytes() == before
    assert not journal_path(feats).exists() and not (tmp_path / "labels.json").exists()


def test_partial_applies_the_valid_rows_and_reports_the_rest(cli, tmp_path, feats):
    csv = write_csv(tmp_path, BAD_CSV)
    result = cli("label", feats, "--csv", csv, "--partial")
    assert result.exit_code == 0
    skipped = [line for line in result.stderr.splitlines() if line.startswith("skipped: ")]
    assert skipped[0] == f"skipped: {csv}:3: unknown frame 'cam9/0' (not in feats.json)"
    assert len(skipped) == 5
    assert stored_labels(feats) == unlabelled(cam1_0=1)  # the conflicting cam1/20 is left alone
    assert [e.key for e in audit_of(feats).events] == ["cam1/0"]


def test_a_first_row_with_a_numeric_label_is_data_not_a_header(cli, tmp_path, feats):
    csv = write_csv(tmp_path, "cam1/0,2\ncam1/10,1\n")
    result = cli("label", feats, "--csv", csv)
    assert result.stderr.splitlines()[0] == f"error: {csv}:1: label '2' is not 0 or 1"
    ok = write_csv(tmp_path, "cam1;0;1\ncam2;30;0\n", "three.csv")
    assert cli("label", feats, "--csv", ok).exit_code == 0
    assert stored_labels(feats) == unlabelled(cam1_0=1, cam2_30=0)


def test_labels_by_position_are_refused(cli, tmp_path, feats):
    csv = write_csv(tmp_path, "label\n1\n0\n")
    assert cli("label", feats, "--csv", csv).stderr == (
        f"error: {csv}:1: expected 2 columns (frame, label) or 3 (video, frame, label), got 1; "
        "labels are matched by frame, never by their position in the file\n"
    )


def test_a_file_name_shared_by_two_videos_must_be_given_as_a_key(cli, tmp_path):
    feats = tmp_path / "feats.json"
    records = [FrameRecord(video_name=v, frame=10, file=f"{v}/000010.jpg") for v in ("a", "b")]
    atomic_write_json(feats, FeatureStore(frames=records))
    csv = write_csv(tmp_path, "000010.jpg,1\n")
    result = cli("label", feats, "--csv", csv)
    assert result.stderr.splitlines()[0] == (
        f"error: {csv}:1: '000010.jpg' matches 2 frames (a/10, b/10); give the video/frame key"
    )


def test_videos_then_ranges_override_broad_to_specific(cli, feats):
    result = cli("label", feats, "--video", "cam1=0", "--ranges", "cam1:20-40=1", "--ranges", "cam2:0-10=1")
    assert result.exit_code == 0, result.stderr
    assert stored_labels(feats) == unlabelled(
        cam1_0=0, cam1_10=0, cam1_20=1, cam1_30=1, cam1_40=1, cam1_50=0, cam2_0=1, cam2_10=1
    )
    sources = {e.key: e.source for e in audit_of(feats).events}
    assert sources["cam1/0"] == "video:cam1=0"
    assert sources["cam1/30"] == "ranges:cam1:20-40=1"
    assert cli("label", feats, "--ranges", "cam1:25-45=u").exit_code == 0
    assert stored_labels(feats)["cam1/30"] is None
    assert stored_labels(feats)["cam1/40"] is None


def test_bad_options_are_named_exactly(cli, feats):
    result = cli(
        "label", feats, "--video", "cam9=1", "--video", "cam1=2", "--video", "cam2", "--ranges", "cam1:40-20=1",
        "--ranges", "cam1:11-19=1", "--ranges", "cam1:0-20=1", "--ranges", "cam1:20-30=0", "--ranges", "cam1=1",
    )  # fmt: skip
    assert result.exit_code == 1
    assert result.stderr.splitlines() == [
        "error: --video cam9=1: no video 'cam9' in feats.json (videos: cam1, cam2)",
        "error: --video cam1=2: label '2' is not 0, 1 or u",
        "error: --video cam2: expected NAME=0, NAME=1 or NAME=u",
        "error: --ranges cam1:40-20=1: start 40 is after end 20",
        "error: --ranges cam1:11-19=1: no frame of 'cam1' has an index in 11-19",
        "error: --ranges cam1:20-30=0: conflicts with --ranges cam1:0-20=1 on cam1/20: 0 here, 1 there; "
        "neither applies",
        "error: --ranges cam1=1: expected NAME:START-END=0|1|u, e.g. cam1:100-250=1",
        "error: nothing written: 7 problems; fix them, or add --partial to apply the other 3 labels",
    ]


@pytest.mark.parametrize("where", ["nope", "feats.json"])
def test_frames_that_is_no_folder_is_named_as_the_option(cli, feats, where):
    result = cli("label", feats, "--frames", feats.parent / where, "--summary")
    assert result.exit_code == 1
    problem = "is a file" if where == "feats.json" else "no such folder"
    assert result.stderr == (
        f"error: --frames {feats.parent / where}: {problem}; give the folder that holds the store's images\n"
    )


def test_an_option_wrong_twice_is_named_for_its_first_fault(cli, feats):
    """A malformed value, then a bad label, then what the value names: each --video or --ranges gets one line."""
    long = "1" * (MAX_FRAME_DIGITS + 1)
    result = cli(
        "label", feats, "--video", "cam9=2", "--ranges", f"cam9:{long}-1=1", "--ranges", "cam9:40-20=2",
        "--ranges", "cam9:40-20=1", "--ranges", "cam9:0-20=1",
    )  # fmt: skip
    assert result.exit_code == 1
    assert result.stderr.splitlines() == [
        "error: --video cam9=2: label '2' is not 0, 1 or u",
        f"error: --ranges cam9:{long}-1=1: frame numbers have at most {MAX_FRAME_DIGITS} digits",
        "error: --ranges cam9:40-20=2: label '2' is not 0, 1 or u",
        "error: --ranges cam9:40-20=1: start 40 is after end 20",
        "error: --ranges cam9:0-20=1: no video 'cam9' in feats.json (videos: cam1, cam2)",
        "error: nothing written: 5 problems; fix them",
    ]


def test_clear_alone_unsets_all_and_with_a_csv_replaces_all(cli, tmp_path):
    feats = make_dataset(tmp_path, labels={"cam1/0": 1, "cam1/10": 0, "cam2/0": 1})
    csv = write_csv(tmp_path, "cam2/30,1\n")
    assert cli("label", feats, "--clear", "--csv", csv).exit_code == 0
    assert stored_labels(feats) == unlabelled(cam2_30=1)
    assert cli("label", feats, "--clear").exit_code == 0
    assert stored_labels(feats) == unlabelled()
    events = audit_of(feats).events
    assert [(e.key, e.label, e.previous, e.source) for e in events[:3]] == [
        ("cam1/0", None, 1, "clear"),
        ("cam1/10", None, 0, "clear"),
        ("cam2/0", None, 1, "clear"),
    ]


def legacy_file(path: Path, labels: dict) -> Path:
    items = [
        {"video_name": key.split("/")[0], "frame": int(key.split("/")[1]), "label": label,
         "object_detection": {"pred_boxes": [], "scores": []}, "keypoint_detection": {"pred_boxes": [], "scores": []},
         "head_pose_estimation": {"predictions": [], "pred_boxes": []}}
        for key, label in labels.items()
    ]  # fmt: skip
    path.write_text(json.dumps(items))
    return path


def test_from_copies_by_key_from_a_legacy_store(cli, tmp_path, feats):
    legacy = legacy_file(tmp_path / "authors.json", {"cam2/10": 1, "cam1/50": 0, "cam7/0": 1})
    result = cli("label", feats, "--from", legacy)
    assert result.exit_code == 1
    assert result.stderr.splitlines()[-2:] == [
        f"error: {legacy}: frame 'cam7/0' is not in feats.json",
        "error: nothing written: 1 problem; fix them, or add --partial to apply the other 2 labels",
    ]
    result = cli("label", feats, "--from", legacy, "--partial")
    assert result.exit_code == 0
    assert f"{legacy}: legacy list layout (authors' release), normalised on load: 3 frames" in flat(result.stderr)
    assert stored_labels(feats) == unlabelled(cam2_10=1, cam1_50=0)
    assert {e.source for e in audit_of(feats).events} == {f"from:{legacy}"}


def test_from_a_file_of_another_kind_says_it_holds_no_labels(cli, tmp_path, feats):
    splits = tmp_path / "splits.json"
    splits.write_text('{"kind": "splits", "schema_version": 1, "splits": []}')
    result = cli("label", feats, "--from", splits)
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: --from {splits}: holds 'splits', not labels; give a feature store, a labels journal or a frames "
        "folder\n"
    )


def test_a_frames_folder_keeps_labels_in_its_labels_json_which_from_copies(cli, tmp_path):
    make_dataset(tmp_path, images=True)
    frames = tmp_path / "frames"
    assert cli("label", frames, "--ranges", "cam1:10-20=1", "--video", "cam2=0").exit_code == 0
    audit = LabelsAudit.model_validate_json((frames / "labels.json").read_text())
    assert audit.store == "."
    (tmp_path / "other").mkdir()
    other = make_dataset(tmp_path / "other")
    result = cli("label", other, "--from", frames)
    assert result.exit_code == 0, result.stderr
    assert stored_labels(other) == unlabelled(cam1_10=1, cam1_20=1, cam2_0=0, cam2_10=0, cam2_20=0, cam2_30=0)


def test_a_legacy_store_is_labelled_into_a_new_normalised_store(cli, tmp_path):
    legacy = legacy_file(tmp_path / "authors.json", {"v/0": 1, "v/10": None})
    before = legacy.read_bytes()
    result = cli("label", legacy, "--video", "v=0")
    assert result.stderr.splitlines()[-1] == (
        f"error: {legacy}: legacy list layout (authors' release); labels are saved in a normalised store, "
        "which is never written over the original: add -o NEW.json"
    )
    out = tmp_path / "new" / "feats.json"
    assert cli("label", legacy, "--ranges", "v:10-10=0", "-o", out).exit_code == 0
    assert legacy.read_bytes() == before
    assert stored_labels(out) == {"v/0": 1, "v/10": 0}
    assert [(e.key, e.label) for e in audit_of(out).events] == [("v/10", 0)]
    again = cli("label", legacy, "--video", "v=1", "-o", out)
    assert again.stderr.splitlines()[-1] == (
        f"error: {out}: exists; label it in place (handover label {out} ...) or choose a new -o path"
    )


def test_summary_prints_json_on_stdout_and_a_table_on_stderr(cli, tmp_path):
    feats = make_dataset(tmp_path, labels={"cam1/0": 1, "cam1/10": 1, "cam1/20": 0, "cam2/30": 0})
    result = cli("label", feats, "--summary")
    assert result.exit_code == 0
    summary = json.loads(result.stdout)
    assert {k: summary[k] for k in ("frames", "handover", "not_handover", "unlabelled")} == {
        "frames": 10, "handover": 2, "not_handover": 2, "unlabelled": 6,
    }  # fmt: skip
    assert summary["videos"][0] == {
        "video": "cam1", "frames": 6, "handover": 2, "not_handover": 1, "unlabelled": 3,
        "unlabelled_frames": [30, 40, 50],
    }  # fmt: skip
    assert "30-50" in result.stderr and "unlabelled" in result.stderr


def test_nothing_to_do_and_serve_with_other_sources_are_refused(cli, feats):
    assert cli("label", feats).stderr == (
        "error: nothing to do: give --csv, --video, --ranges, --from, --clear, --summary or --serve\n"
    )
    assert cli("label", feats, "--serve", "--video", "cam1=1").stderr == (
        "error: --serve labels in the browser; run --video without --serve\n"
    )


def test_a_journal_that_names_another_store_is_never_written(cli, tmp_path, feats):
    """`other.json`'s journal copied (or its store renamed) to this store's journal name."""
    journal = journal_path(feats)
    atomic_write_json(journal, LabelsAudit(store="other.json"))
    result = cli("label", feats, "--video", "cam1=1")
    assert result.stderr == (
        f"error: {journal}: is the label journal of 'other.json', not 'feats.json'; "
        "move it away to start a journal of its own\n"
    )
    assert cli("label", feats, "--summary").exit_code == 0
    assert LabelsAudit.model_validate_json(journal.read_text()).events == []


# --- a journal per store: stores share a folder; the old shared labels.json is read and moved ------------------


def two_stores(tmp_path: Path) -> tuple[Path, Path]:
    feats = make_dataset(tmp_path)
    other = tmp_path / "other.json"
    other.write_bytes(feats.read_bytes())
    return feats, other


def test_two_stores_in_one_folder_each_keep_their_own_journal(cli, tmp_path):
    feats, other = two_stores(tmp_path)
    assert cli("label", feats, "--video", "cam1=1").exit_code == 0
    result = cli("label", other, "--video", "cam2=0")
    assert result.exit_code == 0, result.stderr
    assert stored_labels(feats) == unlabelled(**{f"cam1_{f}": 1 for f in VIDEOS["cam1"]})
    assert stored_labels(other) == unlabelled(**{f"cam2_{f}": 0 for f in VIDEOS["cam2"]})
    assert (audit_of(feats).store, audit_of(other).store) == ("feats.json", "other.json")
    assert {e.key for e in audit_of(other).events} == {f"cam2/{f}" for f in VIDEOS["cam2"]}
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == [
        "feats.json", "feats.json.labels.json", "feats.json.lock", "other.json", "other.json.labels.json",
        "other.json.lock",
    ]  # fmt: skip
    assert not (tmp_path / "labels.json").exists()


def test_a_store_written_with_o_beside_another_leaves_the_other_labellable(cli, tmp_path):
    """The reported case: `label legacy.json ... -o store.json` took the folder's labels.json for store.json."""
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps([{"video_name": "v", "frame": 0, "label": None}]))
    assert cli("label", legacy, "--video", "v=1", "-o", tmp_path / "store.json").exit_code == 0
    feats = make_dataset(tmp_path)
    result = cli("label", feats, "--video", "cam1=0")
    assert result.exit_code == 0, result.stderr
    assert stored_labels(tmp_path / "store.json") == {"v/0": 1}
    assert audit_of(tmp_path / "store.json").store == "store.json" and audit_of(feats).store == "feats.json"


def old_journal(folder: Path, store: str, labels: dict) -> Path:
    """`labels.json` as versions before per-store journals wrote it for `store`."""
    events = [
        LabelEvent(key=key, label=label, previous=None, source="video", user="u") for key, label in labels.items()
    ]
    path = folder / "labels.json"
    atomic_write_json(path, LabelsAudit(store=store, events=events))
    return path


def test_an_old_labels_json_of_the_store_is_read_rolled_forward_and_moved_by_the_next_write(tmp_path):
    feats = make_dataset(tmp_path)
    old = old_journal(tmp_path, "feats.json", {"cam1/0": 1, "cam2/0": 0})  # the store lacks them (a re-extraction)
    notices = []
    book = LabelBook.open(feats, notice=notices.append)
    assert book.labels == stored_labels(feats) == unlabelled(cam1_0=1, cam2_0=0)
    assert notices == [
        f"{feats}: restored 2 labels recorded in labels.json that the store lacked "
        "(an interrupted write, or a re-created store)"
    ]
    assert not old.exists() and audit_of(feats).store == "feats.json"  # that write moved it
    run_label(feats, LabelOptions(video=["cam2=1"]))
    assert [(e.key, e.label) for e in audit_of(feats).events][:2] == [("cam1/0", 1), ("cam2/0", 0)]
    assert stored_labels(feats) == unlabelled(cam1_0=1, **{f"cam2_{f}": 1 for f in VIDEOS["cam2"]})


def test_an_old_labels_json_is_only_read_until_the_store_has_its_own_journal(tmp_path):
    feats, other = two_stores(tmp_path)
    old = old_journal(tmp_path, "other.json", {"cam1/0": 1})  # another store's: not feats.json's business
    run_label(feats, LabelOptions(video=["cam2=0"]))
    assert old.exists() and stored_labels(feats) == unlabelled(**{f"cam2_{f}": 0 for f in VIDEOS["cam2"]})
    assert stored_labels(other) == unlabelled()
    assert LabelBook.open(other).labels == unlabelled(cam1_0=1)  # still other.json's journal, read in place
    assert not old.exists() and audit_of(other).store == "other.json"
    old_journal(tmp_path, "other.json", {"cam1/0": 0})  # written again by an old version: the new journal wins
    assert LabelBook.open(other).labels == unlabelled(cam1_0=1)
    assert (tmp_path / "labels.json").exists()


def test_a_frames_folder_whose_labels_json_is_a_stores_says_what_to_rename(cli, tmp_path):
    make_dataset(tmp_path / "frames")
    old = old_journal(tmp_path / "frames", "feats.json", {"cam1/0": 1})
    (tmp_path / "frames" / "cam").mkdir()
    Image.new("RGB", (8, 6)).save(tmp_path / "frames" / "cam" / "cam_000001.png")
    result = cli("label", tmp_path / "frames", "--video", "cam=1")
    assert result.stderr.splitlines()[-1] == (
        f"error: {old}: is the label journal of 'feats.json', not '.'; "
        "rename it feats.json.labels.json (its store's own journal), then label this folder"
    )


def test_o_a_folder_asks_for_the_new_stores_file_path(cli, tmp_path):
    legacy = legacy_file(tmp_path / "legacy.json", {"cam1/0": None})
    folder = tmp_path / "labelled"
    folder.mkdir()
    result = cli("label", legacy, "--video", "cam1=1", "-o", folder)
    assert result.exit_code == 1
    assert result.stderr.splitlines()[-1] == (
        f"error: {folder}: is a folder; give the feature store's file path, e.g. {folder / 'feats.json'}"
    )


def test_o_refuses_a_journal_an_earlier_store_of_that_name_left(cli, tmp_path):
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps([{"video_name": "v", "frame": 0, "label": None}]))
    for journal in (journal_path(tmp_path / "store.json"), old_journal(tmp_path, "store.json", {})):
        atomic_write_json(journal, LabelsAudit(store="store.json"))
        result = cli("label", legacy, "--video", "v=1", "-o", tmp_path / "store.json")
        assert result.stderr.splitlines()[-1] == (
            f"error: {journal}: exists already (the label journal of an earlier store.json); "
            "move it away or choose another -o path"
        )
        journal.unlink()


class Crash(Exception):
    pass


def crash_on_write(monkeypatch, target_name: str):
    real = label_book.atomic_write_json

    def write(path, data):
        if Path(path).name == target_name:
            raise Crash(path)
        real(path, data)

    monkeypatch.setattr(label_book, "atomic_write_json", write)


def test_a_crash_after_the_journal_write_is_rolled_forward_on_the_next_open(monkeypatch, feats):
    run_label(feats, LabelOptions(ranges=["cam2:0-10=0"]))  # the store has its id and journal; then a crash relabels
    crash_on_write(monkeypatch, "feats.json")
    with pytest.raises(Crash):
        run_label(feats, LabelOptions(video=["cam2=1"]))
    monkeypatch.undo()
    assert stored_labels(feats) == unlabelled(cam2_0=0, cam2_10=0)  # the store write never happened
    assert len(audit_of(feats).events) == 6  # but the journal has it
    notices = []
    book = LabelBook.open(feats, notice=notices.append)
    assert notices == [
        f"{feats}: restored 4 labels recorded in feats.json.labels.json that the store lacked "
        "(an interrupted write, or a re-created store)"
    ]
    assert book.labels == stored_labels(feats) == unlabelled(cam2_0=1, cam2_10=1, cam2_20=1, cam2_30=1)


def test_a_crash_during_the_journal_write_changes_nothing(monkeypatch, feats):
    run_label(feats, LabelOptions(ranges=["cam1:0-0=1"]))
    before, journal = feats.read_bytes(), journal_path(feats).read_bytes()
    crash_on_write(monkeypatch, "feats.json.labels.json")
    with pytest.raises(Crash):
        run_label(feats, LabelOptions(video=["cam2=1"]))
    assert (feats.read_bytes(), journal_path(feats).read_bytes()) == (before, journal)
    assert [p.name for p in feats.parent.iterdir() if p.name.endswith(".tmp")] == []


def test_a_crash_in_a_stores_first_labelled_write_loses_nothing_and_changes_no_label(monkeypatch, feats):
    """The first write gives the store its id before the journal names it: a crash between leaves a store with an
    id and no journal, which the next write starts."""
    crash_on_write(monkeypatch, "feats.json.labels.json")
    with pytest.raises(Crash):
        run_label(feats, LabelOptions(video=["cam2=1"]))
    monkeypatch.undo()
    assert not journal_path(feats).exists() and stored_labels(feats) == unlabelled()
    store_id = FeatureStore.model_validate_json(feats.read_text()).meta.store_id
    run_label(feats, LabelOptions(video=["cam2=1"]))
    assert audit_of(feats).store_id == store_id is not None
    assert stored_labels(feats) == unlabelled(cam2_0=1, cam2_10=1, cam2_20=1, cam2_30=1)


def test_a_missing_csv_is_one_line(cli, tmp_path, feats):
    result = cli("label", feats, "--csv", tmp_path / "none.csv")
    assert result.stderr == f"error: {tmp_path / 'none.csv'}: cannot read labels CSV (No such file or directory)\n"
    with pytest.raises(InputError):
        run_label(feats, LabelOptions(csv_path=write_csv(tmp_path, "\n\n", "empty.csv")))


# --- a journal is bound to its store by the store id both record ---------------------------------------------------


def test_a_journal_left_beside_a_new_store_of_its_name_is_not_its_own_and_train_writes_nothing(cli, tmp_path):
    """`train` only reads the store: it never rewrites the new store's labels from the old store's journal."""
    feats = write_store(synthetic_store(4, 20, seed=1, labelled=False), tmp_path / "feats.json")
    assert cli("label", feats, "--ranges", "video00:0-95=1").exit_code == 0
    feats.rename(tmp_path / "old.json")
    write_store(synthetic_store(4, 20, seed=2), feats)  # a new, already-labelled store
    before = feats.read_bytes()
    result = cli("train", feats, "-o", tmp_path / "run", "--method", "logreg")
    assert result.exit_code == 0, result.stderr
    assert feats.read_bytes() == before
    journal = journal_path(feats)
    why = (
        f"{journal}: is the label journal of another store (store id {audit_of(feats).store_id}, last named "
        "'feats.json'), not of 'feats.json' (which has no store id)"
    )
    assert flat(result.stderr).startswith(f"{why}; its labels are left out of this command ")
    assert "restored" not in result.stderr
    assert cli("label", feats, "--video", "video01=0").stderr == (
        f"error: {why}; move it away to start a journal of its own\n"
    )
    assert feats.read_bytes() == before
    journal.rename(tmp_path / "old.json.labels.json")  # back beside its own store, which it still labels
    assert cli("label", tmp_path / "old.json", "--video", "video01=0").exit_code == 0
    assert cli("label", feats, "--video", "video01=0").exit_code == 0  # and the new store starts its own


def test_a_store_renamed_with_its_journal_is_labelled_with_its_audit_trail(cli, tmp_path, feats):
    """A store renamed with its journal is labelled on, and keeps its audit trail."""
    assert cli("label", feats, "--video", "cam1=1").exit_code == 0
    renamed = tmp_path / "c.json"
    feats.rename(renamed)
    journal_path(feats).rename(journal_path(renamed))
    result = cli("label", renamed, "--ranges", "cam2:0-10=0")
    assert result.exit_code == 0, result.stderr
    assert stored_labels(renamed) == unlabelled(**{f"cam1_{f}": 1 for f in VIDEOS["cam1"]}, cam2_0=0, cam2_10=0)
    audit = audit_of(renamed)
    store_id = FeatureStore.model_validate_json(renamed.read_text()).meta.store_id
    assert (audit.store, audit.store_id) == ("c.json", store_id)  # its name updated by that write
    assert [(e.key, e.label) for e in audit.events] == [
        *((f"cam1/{f}", 1) for f in VIDEOS["cam1"]),
        ("cam2/0", 0),
        ("cam2/10", 0),
    ]


def test_a_label_set_outside_handover_label_is_kept_and_named_never_rewritten(cli, tmp_path, feats):
    """Where the store holds a label its journal does not say it has, the store's stands: readers say which
    frames and write nothing; the next labelling write records them in the journal."""
    run_label(feats, LabelOptions(video=["cam1=1"]))
    store = FeatureStore.model_validate_json(feats.read_text())
    store.by_key()["cam1/0"].label = 0  # edited outside handover label
    store.by_key()["cam1/10"].label = None  # lost (a store re-written without its labels)
    atomic_write_json(feats, store)
    before = feats.read_bytes()
    notices = []
    labels = {r.key: r.label for r in open_store(feats, notices.append).frames}
    assert labels == unlabelled(**{**{f"cam1_{f}": 1 for f in VIDEOS["cam1"]}, "cam1_0": 0})
    assert feats.read_bytes() == before
    label = f"`handover label {feats} --summary`"
    differ = (
        f"{feats}: 1 labels differ from its journal feats.json.labels.json, set outside handover label (cam1/0; "
        "e.g. cam1/0: 0 in the store, 1 in the journal); the store's are kept"
    )
    assert notices == [
        f"{feats}: 1 labels recorded in feats.json.labels.json that the store lacks are used for this command only "
        f"(an interrupted write, or a re-created store); {label} writes them",
        f"{differ}; {label} records them in the journal",
    ]
    result = cli("label", feats, "--summary")
    assert result.exit_code == 0
    assert flat(f"{differ}; the journal now records them") in flat(result.stderr)
    assert stored_labels(feats) == labels
    last = audit_of(feats).events[-1]
    assert (last.key, last.label, last.previous, last.source) == ("cam1/0", 0, 1, "store")
    notices.clear()
    assert LabelBook.open(feats, notice=notices.append).labels == labels and notices == []


def test_a_journal_and_store_from_before_store_ids_are_bound_by_name_and_given_one(tmp_path, feats):
    events = [{"key": "cam1/0", "label": 1, "previous": None, "source": "video", "user": "u", "time": "t"}]
    journal = journal_path(feats)
    journal.write_text(json.dumps({"schema_version": 1, "kind": "labels", "store": "feats.json", "events": events}))
    notices = []
    assert LabelBook.open(feats, notice=notices.append).labels == unlabelled(cam1_0=1)
    assert notices == [
        f"{feats}: restored 1 labels recorded in feats.json.labels.json that the store lacked "
        "(an interrupted write, or a re-created store)"
    ]
    run_label(feats, LabelOptions(video=["cam2=0"]))  # the next labelled write gives both the store's id
    store_id = FeatureStore.model_validate_json(feats.read_text()).meta.store_id
    assert store_id is not None and audit_of(feats).store_id == store_id
    assert [e.key for e in audit_of(feats).events] == ["cam1/0", *(f"cam2/{f}" for f in VIDEOS["cam2"])]
    assert stored_labels(feats) == unlabelled(cam1_0=1, **{f"cam2_{f}": 0 for f in VIDEOS["cam2"]})


LABELS = st.sampled_from([None, 0, 1])


@given(held=st.lists(LABELS, min_size=4, max_size=4), changes=st.lists(st.tuples(st.integers(0, 4), LABELS)))
def test_a_journal_fills_only_what_the_store_lacks_or_holds_as_before_its_last_change(held, changes):
    entries = [FrameEntry(f"v/{i}", "v", i, None, None, label) for i, label in enumerate(held)]
    events, previous = [], {}
    for frame, label in changes:  # frame 4 is in no store here
        key = f"v/{frame}"
        events.append(LabelEvent(key=key, label=label, previous=previous.get(key), source="video", user="u"))
        previous[key] = label
    found = reconcile(LabelsAudit(store="s.json", events=events), entries)
    last = {event.key: event for event in events}
    for entry in entries:
        event = last.get(entry.key)
        if event is None or event.label == entry.label:
            assert entry.key not in found.fill and entry.key not in found.differ
        elif entry.label is None or entry.label == event.previous:
            assert found.fill[entry.key] == event.label and entry.key not in found.differ
        else:
            assert found.differ[entry.key] == (entry.label, event.label) and entry.key not in found.fill
    assert found.unmatched == (["v/4"] if last.get("v/4") and last["v/4"].label is not None else [])


# --- a folder's labels and a store's keys as image files are added ----------------------------------------------------


def test_labels_of_a_numbered_folder_stay_on_their_images_when_files_are_added(tmp_path, cli):
    """The folder's journal, and a store's through a re-extraction: no label detached, no notice of one."""
    folder = tmp_path / "frames"
    for index in (1, 2, 3):
        write_png(folder / "cam" / f"cam_{index:06d}.png", shade=index)
    assert cli("label", folder, "--video", "cam=1").exit_code == 0
    store = tmp_path / "feats.json"
    extract([folder], store, SERIAL, modules=flat_modules())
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
    extract([folder], store, SERIAL, overwrite=True, modules=flat_modules())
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
    write_png(tmp_path / "frames" / "cam" / "a.png")  # positional keys would shift b.png from cam/1 to cam/2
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


# --- every writer of a store and its journal holds the store's lock and re-reads under it -----------------------------


ROOT = Path(__file__).resolve().parents[1]


def journal(feats: Path) -> dict:
    return replay(audit_of(feats))


def test_a_book_opened_before_another_write_applies_onto_the_files_as_they_are_now(feats):
    browser = LabelBook.open(feats)  # the labeller's copy, read at start-up
    run_label(feats, LabelOptions(video=["cam2=0"]))  # meanwhile, from the command line
    events = browser.apply([Assignment("cam1/0", 1, "browser")], user="tester")
    assert [(e.key, e.label, e.previous) for e in events] == [("cam1/0", 1, None)]
    expected = unlabelled(cam1_0=1, cam2_0=0, cam2_10=0, cam2_20=0, cam2_30=0)
    assert stored_labels(feats) == expected
    assert journal(feats) == {k: v for k, v in expected.items() if v is not None}
    assert browser.labels == expected


def test_a_second_writer_waits_for_the_lock_and_keeps_the_first_writers_labels(monkeypatch, feats):
    first, second = LabelBook.open(feats), LabelBook.open(feats)
    paused, second_done = threading.Event(), threading.Event()
    real_write = label_book.atomic_write_json

    def slow_first_write(path, data):
        if threading.current_thread().name == "first" and not paused.is_set():
            paused.set()  # the first writer has re-read the files and holds the lock
            second_done.wait(timeout=1)  # without a lock the second writer finishes meanwhile
        real_write(path, data)

    monkeypatch.setattr(label_book, "atomic_write_json", slow_first_write)
    thread = threading.Thread(target=first.apply, args=([Assignment("cam1/0", 1, "a")],), name="first")
    thread.start()
    assert paused.wait(timeout=10)
    second.apply([Assignment("cam2/0", 0, "b")])
    second_done.set()
    thread.join()
    assert stored_labels(feats) == unlabelled(cam1_0=1, cam2_0=0)
    assert journal(feats) == {"cam1/0": 1, "cam2/0": 0}
    assert lock_path(feats).name == "feats.json.lock" and lock_path(feats).exists()


def label_in_processes(commands: list[list]) -> list[subprocess.Popen]:
    """`handover label ARGS...` for each list of arguments, each in its own process, all at once."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return [
        subprocess.Popen(
            [sys.executable, "-m", "handover_cli", "label", *map(str, arguments)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for arguments in commands
    ]


def run_threads(threads: list[threading.Thread], processes: list[subprocess.Popen]) -> list[bytes]:
    """Run the threads while the processes run; the processes' stderr."""
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    return [process.communicate(timeout=60)[1] for process in processes]


def test_browser_and_command_line_writers_at_once_keep_every_acknowledged_label(tmp_path):
    videos = {"web": list(range(16)), "cli0": [0, 1, 2], "cli1": [0, 1, 2], "cli2": [0, 1, 2]}
    feats = make_dataset(tmp_path, videos=videos)
    csv = write_csv(tmp_path, "frame,label\ncli2/0,1\ncli2/1,0\ncli2/2,1\n")
    commands = [["--video", "cli0=1"], ["--ranges", "cli1:0-2=0"], ["--csv", str(csv)]]
    served = Served(feats)
    answers: dict[str, int] = {}
    try:
        processes = label_in_processes([[feats, *command] for command in commands])

        def post(frame: int) -> None:
            key = f"web/{frame}"
            answers[key] = served.post({"keys": [key], "label": frame % 2})[0]

        errors = run_threads([threading.Thread(target=post, args=(frame,)) for frame in videos["web"]], processes)
    finally:
        served.close()
    assert [process.returncode for process in processes] == [0, 0, 0], errors
    assert not [error for error in errors if b"restored" in error]  # nothing was lost, so nothing is restored
    assert answers == {f"web/{frame}": 200 for frame in videos["web"]}
    expected = {
        **{f"web/{frame}": frame % 2 for frame in videos["web"]},
        **{f"cli0/{frame}": 1 for frame in range(3)},
        **{f"cli1/{frame}": 0 for frame in range(3)},
        **{"cli2/0": 1, "cli2/1": 0, "cli2/2": 1},
    }
    assert stored_labels(feats) == expected
    assert journal(feats) == expected
    assert len(audit_of(feats).events) == len(expected)


def test_two_stores_in_one_folder_are_served_and_labelled_at_once_each_under_its_own_lock(tmp_path):
    """One journal and one lock per store, so neither waits for nor writes over the other."""
    videos = {"web": list(range(8)), "cli": [0, 1, 2]}
    first = make_dataset(tmp_path, videos=videos)
    second = tmp_path / "second.json"
    second.write_bytes(first.read_bytes())
    servers = {path: Served(path) for path in (first, second)}
    answers = []
    try:
        processes = label_in_processes([[first, "--video", "cli=1"], [second, "--video", "cli=0"]])
        threads = [
            threading.Thread(
                target=lambda served=served, frame=frame, label=label: answers.append(
                    served.post({"keys": [f"web/{frame}"], "label": label})[0]
                )
            )
            for (served, label) in ((servers[first], 1), (servers[second], 0))
            for frame in videos["web"]
        ]
        errors = run_threads(threads, processes)
    finally:
        for served in servers.values():
            served.close()
    assert [process.returncode for process in processes] == [0, 0], errors
    assert answers == [200] * 16
    for path, label in ((first, 1), (second, 0)):
        expected = {f"{video}/{frame}": label for video, frames in videos.items() for frame in frames}
        assert stored_labels(path) == journal(path) == expected
        assert audit_of(path).store == path.name
        assert lock_path(path).exists()
    assert not (tmp_path / "labels.json").exists()


# --- frame numbers too long, CSV cells, and rows that only look like a header -----------------------------------------


@functools.cache
def opened(feats: Path) -> LabelBook:
    """One book per store for the many examples of a property test that only reads it."""
    return LabelBook.open(feats)


def test_a_frame_number_of_5000_digits_is_one_line_not_a_traceback(cli, tmp_path, feats):
    result = cli("label", feats, "--ranges", f"cam1:0-{DIGITS}=1")
    assert result.stderr.splitlines() == [
        f"error: --ranges cam1:0-{DIGITS}=1: frame numbers have at most 18 digits",
        "error: nothing written: 1 problem; fix them",
    ]
    csv = write_csv(tmp_path, f"cam1/{DIGITS},1\ncam1,{DIGITS},1\n")
    result = cli("label", feats, "--csv", csv)
    shown = f"'cam1/{'9' * 55}…'"
    assert result.stderr.splitlines() == [
        f"error: {csv}:1: unknown frame {shown} (not in feats.json)",
        f"error: {csv}:2: expected 2 columns like the first row, got 3",
        "error: nothing written: 2 problems; fix them",
    ]
    three = write_csv(tmp_path, f"cam1,{DIGITS},1\ncam1,10,{DIGITS}\n", "three.csv")
    assert cli("label", feats, "--csv", three).stderr.splitlines()[:2] == [
        f"error: {three}:1: unknown frame {shown} (not in feats.json)",
        f"error: {three}:2: label '{'9' * 60}…' is not 0 or 1",
    ]


# Digit strings of every length, past Python's int() limit of 4300 digits too.
NUMBERS = st.text("0123456789", min_size=1, max_size=25) | st.integers(18, 6000).map(lambda n: "1" * n)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(start=NUMBERS, end=NUMBERS)
def test_any_range_of_digits_labels_frames_or_is_one_problem(feats, start, end):
    book = LabelBook.open(feats)
    assignments, problems = ranges_layer([f"cam1:{start}-{end}=1"], book)
    assert bool(assignments) != bool(problems) and len(problems) <= 1
    for key in assignments:
        assert int(start) <= book.index[key].frame <= int(end)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.text(max_size=300) | NUMBERS.map("cam1/{}".format) | NUMBERS.map("cam1_{}.jpg".format))
def test_any_csv_frame_cell_names_one_frame_or_says_why_not(feats, name):
    key, why = opened(feats).resolve_name(name)
    assert (key is None) != (why is None)
    assert why is None or len(why) < 200


@pytest.mark.parametrize(
    "first_row,problem",
    [
        ("cam1/0,true", "label 'true' is not 0 or 1"),
        ("cam1/0,", "label '' is not 0 or 1"),
        ("cam1/0,x", "label 'x' is not 0 or 1"),
        ("cam1/0,\x00", "label '\\x00' is not 0 or 1"),
        ("video00/0,true", "unknown frame 'video00/0' (not in feats.json)"),
        ("frame,handover", "unknown frame 'frame' (not in feats.json)"),
    ],
)
def test_a_first_row_that_only_looks_like_a_header_is_data_and_is_reported(cli, tmp_path, feats, first_row, problem):
    csv = write_csv(tmp_path, f"{first_row}\ncam1/10,1\n")
    before = feats.read_bytes()
    assert cli("label", feats, "--csv", csv).stderr.splitlines() == [
        f"error: {csv}:1: {problem}",
        "error: nothing written: 1 problem; fix them, or add --partial to apply the other 1 label",
    ]
    assert feats.read_bytes() == before


@pytest.mark.parametrize("header", ["frame,label", "Frame,Label", "video,frame,labels"])
def test_a_first_row_whose_label_cell_is_a_header_word_is_the_header(cli, tmp_path, feats, header):
    row = "cam1,10,1" if header.count(",") == 2 else "cam1/10,1"
    csv = write_csv(tmp_path, f"{header}\n{row}\n")
    assert cli("label", feats, "--csv", csv).exit_code == 0
    assert stored_labels(feats) == unlabelled(cam1_10=1)


# --- a store normalised from the legacy file is labelled in place -----------------------------------------------------


LEGACY_SAMPLE = Path(__file__).parent / "data" / "legacy_sample.json"


def test_a_store_normalised_from_the_legacy_file_is_labelled_in_place(cli, tmp_path):
    legacy = tmp_path / "legacy.json"
    shutil.copy(LEGACY_SAMPLE, legacy)
    store = tmp_path / "labelled" / "store.json"
    assert cli("label", legacy, "--video", "vid1=1", "-o", store).exit_code == 0
    assert json.loads(store.read_text())["meta"]["legacy_source"] == str(legacy)
    csv = write_csv(tmp_path, "frame,label\nvid2/0,1\n")
    result = cli("label", store, "--csv", csv)
    assert result.exit_code == 0, result.stderr
    assert stored_labels(store) == {"vid1/0": 1, "vid1/10": 1, "vid1/20": 1, "vid2/0": 1}
    served = Served(store)
    try:
        served.book.check_writable()
        assert served.post({"keys": ["vid1/10"], "label": 0})[0] == 200
    finally:
        served.close()
    assert stored_labels(store) == {"vid1/0": 1, "vid1/10": 0, "vid1/20": 1, "vid2/0": 1}
    assert legacy.read_bytes() == LEGACY_SAMPLE.read_bytes()
    assert cli("label", legacy, "--video", "vid1=0").stderr.splitlines()[-1] == (
        f"error: {legacy}: legacy list layout (authors' release); labels are saved in a normalised store, "
        "which is never written over the original: add -o NEW.json"
    )


# --- every command that opens a store uses its journal's labels, and writes nothing -----------------------------------


def detach(store: FeatureStore, path: Path) -> dict[str, int]:
    """Write `store` at `path` with its labels in the journal only, as `extract --overwrite` leaves a labelled
    store (or a crash between the two writes); returns the labels."""
    labels = {record.key: record.label for record in store.frames if record.label is not None}
    events = [
        LabelEvent(key=key, label=label, previous=None, source="video", user="u") for key, label in labels.items()
    ]
    atomic_write_json(journal_path(path), LabelsAudit(store=path.name, events=events))
    for record in store.frames:
        record.label = None
    write_store(store, path)
    return labels


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A logistic model trained on a synthetic store (what predict needs)."""
    folder = tmp_path_factory.mktemp("model")
    store_path = write_store(synthetic_store(3, 10, seed=4, p_bad=0.0), folder / "feats.json")
    train(store_path, folder / "run", make_config(method="logreg"), QUIET)
    return folder / "run"


def _train(path, tmp_path, model_dir):
    metrics = train(path, tmp_path / "run", make_config(method="logreg"), QUIET)
    return 30 - metrics.n_excluded


def _merge(path, tmp_path, model_dir):
    merge_stores([path], tmp_path / "all.json")
    return sum(record.label is not None for record in load_feature_store(tmp_path / "all.json").frames)


def _predict(path, tmp_path, model_dir):
    return predict([path], PredictConfig(model=model_dir, output=tmp_path / "p.jsonl")).frames


def _render(path, tmp_path, model_dir):
    return len(render_skeleton_images(path, tmp_path / "skeletons", size=32))


def _label_from(path, tmp_path, model_dir):
    target = write_store(synthetic_store(3, 10, seed=4, p_bad=0.0, labelled=False), tmp_path / "other" / "feats.json")
    return len(run_label(target, LabelOptions(source=path)).events)


@pytest.mark.parametrize("command", [_train, _merge, _predict, _render, _label_from])
def test_a_command_that_opens_a_store_uses_its_journals_labels_and_writes_nothing(tmp_path, model_dir, command):
    path = tmp_path / "feats.json"
    labels = detach(synthetic_store(3, 10, seed=4, p_bad=0.0), path)
    before = path.read_bytes()
    notices = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(QUIET, "notice", notices.append)
        result = command(path, tmp_path, model_dir)
    assert result == (30 if command in (_predict, _render) else len(labels))  # every frame, or every label
    assert path.read_bytes() == before
    assert notices[:1] == [
        f"{path}: {len(labels)} labels recorded in feats.json.labels.json that the store lacks are used for this "
        f"command only (an interrupted write, or a re-created store); `handover label {path} --summary` writes them"
    ]


def test_extract_overwrite_keeps_the_labels_of_the_store_it_replaces(tmp_path):
    frames = make_frames(tmp_path)
    output = tmp_path / "feats.json"
    extract([frames], output, CONFIG, modules=fake_modules())
    run_label(output, LabelOptions(ranges=["clip:0-1=1", "clip:2-4=0"]))
    notices = []
    reporter = Reporter(console=Console(stderr=True, width=10_000, highlight=False))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(reporter, "notice", notices.append)
        extract([frames], output, CONFIG, overwrite=True, reporter=reporter, modules=fake_modules())
    assert stored_labels(output) == {"clip/0": 1, "clip/1": 1, "clip/2": 0, "clip/3": 0, "clip/4": 0}
    assert f"{output}: restored 5 labels recorded in feats.json.labels.json that the store lacked " in " ".join(notices)


def test_a_reader_uses_the_journals_labels_without_the_lock_a_read_only_folder_refuses(tmp_path, monkeypatch):
    path = tmp_path / "feats.json"
    labels = detach(synthetic_store(3, 10, seed=4, p_bad=0.0), path)
    before = path.read_bytes()

    def read_only(_):
        raise OutputError(
            f"{path}.lock: cannot create the lock file (Read-only file system); choose a writable location"
        )

    monkeypatch.setattr(label_book, "store_lock", read_only)
    notices = []
    store = open_store(path, notices.append)
    assert {r.key: r.label for r in store.frames if r.label is not None} == labels
    assert path.read_bytes() == before
    assert notices == [
        f"{path}: {len(labels)} labels recorded in feats.json.labels.json that the store lacks are used for this "
        f"command only (an interrupted write, or a re-created store); `handover label {path} --summary` writes them"
    ]


def test_a_damaged_journal_stops_the_label_command_but_not_a_reader(tmp_path, cli):
    path = write_store(synthetic_store(2, 5, seed=4, p_bad=0.0), tmp_path / "feats.json")
    journal_path(path).write_text('{"kind": "labels", "events": [')
    notices = []
    assert len(open_store(path, notices.append).frames) == 10
    problem = f"{journal_path(path)}: not valid JSON (line 1, column 31: Expecting value)"
    assert notices == [f"{problem}; its labels are left out of this command"]
    assert cli("label", path, "--video", "v0=1").stderr.splitlines()[-1] == f"error: {problem}"


def test_a_write_between_reading_the_store_and_its_journal_restores_nothing(monkeypatch, feats):
    """The other writer (journal, then store) finished after this open read the store and before it read the
    journal: the journal's new labels are in the store by then, so nothing is restored and nothing is said."""
    real = label_book.load_feature_store
    meanwhile = []

    def load_then_another_writer(path, notice=None):
        store = real(path, notice=notice)
        if not meanwhile:
            meanwhile.append(path)
            run_label(feats, LabelOptions(video=["cam2=1"]))
        return store

    monkeypatch.setattr(label_book, "load_feature_store", load_then_another_writer)
    notices = []
    book = LabelBook.open(feats, notice=notices.append)
    assert notices == []
    assert book.labels == stored_labels(feats) == unlabelled(cam2_0=1, cam2_10=1, cam2_20=1, cam2_30=1)


def test_plan_labels_takes_each_source_by_the_name_of_its_option():
    # run_label passes `options.<name>` as `<name>=`: a renamed parameter would be one more name to map
    sources = set(inspect.signature(plan_labels).parameters) - {"book", "notice"}
    assert sources == {"csv_path", "video", "ranges", "clear", "source"}
    assert sources <= set(LabelOptions.model_fields)
