"""Labelling under hostile use: writers in several processes at once, odd CSV rows and option values, hostile
request bodies and links, and a store normalised from the authors' legacy file (issue 10, items 1, 9-11, 14);
hard links to the journal, every command using a store's journal, and no spurious restore notice under
concurrent writers (issue 21, rows 7, 25, 26; issue 26, row 2: commands that only read a store never write it)."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from fake_perception import CONFIG, fake_modules, make_frames
from helpers import Served, audit_of, make_dataset, stored_labels, unlabelled, write_csv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image
from rich.console import Console

from handover_cli.console import QUIET, Reporter
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import OutputError
from handover_cli.io.store import atomic_write_json, lock_path
from handover_cli.labels import book as label_book
from handover_cli.labels.assignments import ranges_layer
from handover_cli.labels.book import Assignment, LabelBook, journal_path, open_store
from handover_cli.labels.journal import replay
from handover_cli.learning.option_values import make_config
from handover_cli.schemas import FeatureStore, LabelEvent, LabelsAudit, load_feature_store
from handover_cli.stages.extract import extract, merge_stores
from handover_cli.stages.label import run_label
from handover_cli.stages.predict import PredictConfig, predict
from handover_cli.stages.render_skeleton import render_skeleton_images
from handover_cli.stages.train import train

ROOT = Path(__file__).resolve().parents[1]
LEGACY_SAMPLE = Path(__file__).parent / "data" / "legacy_sample.json"
DIGITS = "9" * 5000


def journal(feats: Path) -> dict:
    return replay(audit_of(feats))


@pytest.fixture
def feats(tmp_path) -> Path:
    return make_dataset(tmp_path)


@functools.cache
def opened(feats: Path) -> LabelBook:
    """One book per store for the many examples of a property test that only reads it."""
    return LabelBook.open(feats)


# --- item 1: every writer of a store and its journal holds the store's lock and re-reads under it ----------------


def test_a_book_opened_before_another_write_applies_onto_the_files_as_they_are_now(feats):
    browser = LabelBook.open(feats)  # the labeller's copy, read at start-up
    run_label(feats, videos=["cam2=0"])  # meanwhile, from the command line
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
    """Issue 20: one journal and one lock per store, so neither waits for nor writes over the other."""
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


# --- item 9: numbers too long for a frame, and hostile request bodies ------------------------------------------


def test_a_frame_number_of_5000_digits_is_one_line_not_a_traceback(cli, tmp_path, feats):
    result = cli("label", feats, "--ranges", f"cam1:0-{DIGITS}=1")
    assert result.stderr.splitlines() == [
        f"error: --ranges cam1:0-{DIGITS}=1: frame numbers have at most 18 digits",
        "error: nothing written: 1 problem; fix them, or add --partial to apply the other 0 labels",
    ]
    csv = write_csv(tmp_path, f"cam1/{DIGITS},1\ncam1,{DIGITS},1\n")
    result = cli("label", feats, "--csv", csv)
    shown = f"'cam1/{'9' * 55}…'"
    assert result.stderr.splitlines() == [
        f"error: {csv}:1: unknown frame {shown} (not in feats.json)",
        f"error: {csv}:2: expected 2 columns like the first row, got 3",
        "error: nothing written: 2 problems; fix them, or add --partial to apply the other 0 labels",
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


HOSTILE_BODIES = [
    ("[" * 100_000 + "]" * 100_000, "body is nested too deeply"),
    ('{"keys": ["cam1/0"], "label": ' + "[" * 100_000 + "]" * 100_000 + "}", "body is nested too deeply"),
    ('{"keys": ["cam1/0"], "label": ' + DIGITS + "}", "body is not valid JSON (a number has too many digits)"),
    ('{"keys": [' + DIGITS + '], "label": 1}', "body is not valid JSON (a number has too many digits)"),
]


@pytest.mark.parametrize("body,message", HOSTILE_BODIES, ids=["deep", "deep-label", "long-label", "long-key"])
def test_a_hostile_post_body_gets_a_400_and_changes_nothing(feats, body, message):
    before = feats.read_bytes()
    served = Served(feats)
    try:
        status, _, answer = served.post(body)
        assert (status, answer) == (400, {"error": message})
        assert served.request("GET", "/api/frames")[0] == 200
    finally:
        served.close()
    assert feats.read_bytes() == before


# --- item 10: only a literal header word makes the first row a header --------------------------------------------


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


# --- item 11: served files are checked by their target, and never to another site --------------------------------


@pytest.fixture
def with_images(tmp_path) -> Path:
    feats = make_dataset(tmp_path, images=True)
    os.symlink(feats, tmp_path / "frames" / "store.jpg")
    return feats


IMAGE = "/files/frames/cam1/cam1_000000.jpg"


def test_a_link_named_like_an_image_to_a_file_that_is_not_one_is_refused(with_images):
    served = Served(with_images)
    try:
        status, _, answer = served.request("GET", "/files/frames/store.jpg")
        assert (status, answer) == (404, {"error": "no such image (only the dataset's frames are served)"})
    finally:
        served.close()


def test_a_hard_link_named_like_an_image_to_the_journal_is_not_served(with_images):
    """A hard link is the file itself (no symlink to resolve): only the dataset's frames are served."""
    run_label(with_images, videos=["cam1=1"])
    journal_file = journal_path(with_images)
    os.link(journal_file, with_images.parent / "frames" / "x.jpg")
    served = Served(with_images)
    try:
        status, _, answer = served.request("GET", "/files/frames/x.jpg")
    finally:
        served.close()
    assert (status, answer) == (404, {"error": "no such image (only the dataset's frames are served)"})


def test_a_frame_file_replaced_by_a_hard_link_to_the_journal_is_not_served(tmp_path):
    """In the plan, named like the frame it replaced: served only if its content is an image."""
    folder = tmp_path / "frames"
    (folder / "cam").mkdir(parents=True)
    for index in (0, 1):
        Image.new("RGB", (8, 6), (index * 90, 0, 0)).save(folder / "cam" / f"cam_{index:06d}.jpg")
    run_label(folder, videos=["cam=1"])
    served = Served(folder)
    try:
        (folder / "cam" / "cam_000001.jpg").unlink()
        os.link(folder / "labels.json", folder / "cam" / "cam_000001.jpg")
        status, _, answer = served.request("GET", "/files/cam/cam_000001.jpg")
        assert served.request("GET", "/files/cam/cam_000000.jpg")[0] == 200
    finally:
        served.close()
    assert (status, answer) == (404, {"error": "no such image (the file is not an image)"})


def test_files_are_same_origin_only_and_refused_to_another_site(with_images):
    served = Served(with_images)
    try:
        status, response, _ = served.request("GET", IMAGE, headers={"Sec-Fetch-Site": "same-origin"})
        assert status == 200 and response.getheader("Cross-Origin-Resource-Policy") == "same-origin"
        etag = response.getheader("ETag")
        status, response, _ = served.request("GET", IMAGE, headers={"If-None-Match": etag})
        assert status == 304 and response.getheader("Cross-Origin-Resource-Policy") == "same-origin"
        for path in (IMAGE, "/files/frames/cam1/missing.jpg"):  # the same answer whether the image exists or not
            status, _, answer = served.request("GET", path, headers={"Sec-Fetch-Site": "cross-site"})
            assert (status, answer) == (403, {"error": "files are not served to other sites"})
        assert served.request("GET", IMAGE, headers={"Sec-Fetch-Site": "none"})[0] == 200
    finally:
        served.close()


# --- item 14: a store normalised from the legacy file is labelled in place ---------------------------------------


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


# --- issue 21, row 7: every command that opens a store uses its journal's labels (issue 26, row 2: writing nothing) --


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
    return len(run_label(target, source=path).events)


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
    run_label(output, ranges=["clip:0-1=1", "clip:2-4=0"])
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


# --- issue 21, row 26: no spurious "restored" notice when another writer finished meanwhile ----------------------


def test_a_write_between_reading_the_store_and_its_journal_restores_nothing(monkeypatch, feats):
    """The other writer (journal, then store) finished after this open read the store and before it read the
    journal: the journal's new labels are in the store by then, so nothing is restored and nothing is said."""
    real = label_book.load_feature_store
    meanwhile = []

    def load_then_another_writer(path, notice=None):
        store = real(path, notice=notice)
        if not meanwhile:
            meanwhile.append(path)
            run_label(feats, videos=["cam2=1"])
        return store

    monkeypatch.setattr(label_book, "load_feature_store", load_then_another_writer)
    notices = []
    book = LabelBook.open(feats, notice=notices.append)
    assert notices == []
    assert book.labels == stored_labels(feats) == unlabelled(cam2_0=1, cam2_10=1, cam2_20=1, cam2_30=1)
