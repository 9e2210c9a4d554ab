"""Labelling under hostile use: writers in several processes at once, odd CSV rows and option values, hostile
request bodies and links, and a store normalised from the authors' legacy file (issue 10, items 1, 9-11, 14)."""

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
from helpers import Served, audit_of, make_dataset, stored_labels, unlabelled, write_csv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handover_cli.io.store import lock_path
from handover_cli.labels import book as label_book
from handover_cli.labels.book import Assignment, LabelBook, replay
from handover_cli.labels.sources import ranges_layer
from handover_cli.stages.label import run_label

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


def test_browser_and_command_line_writers_at_once_keep_every_acknowledged_label(tmp_path):
    videos = {"web": list(range(16)), "cli0": [0, 1, 2], "cli1": [0, 1, 2], "cli2": [0, 1, 2]}
    feats = make_dataset(tmp_path, videos=videos)
    csv = write_csv(tmp_path, "frame,label\ncli2/0,1\ncli2/1,0\ncli2/2,1\n")
    commands = [["--video", "cli0=1"], ["--ranges", "cli1:0-2=0"], ["--csv", str(csv)]]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    served = Served(feats)
    answers: dict[str, int] = {}
    try:
        processes = [
            subprocess.Popen(
                [sys.executable, "-m", "handover_cli", "label", str(feats), *command],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            for command in commands
        ]

        def post(frame: int) -> None:
            key = f"web/{frame}"
            answers[key] = served.post({"keys": [key], "label": frame % 2})[0]

        threads = [threading.Thread(target=post, args=(frame,)) for frame in videos["web"]]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=30)
        errors = [process.communicate(timeout=60)[1] for process in processes]
    finally:
        served.close()
    assert [process.returncode for process in processes] == [0, 0, 0], errors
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
        assert (status, answer) == (404, {"error": "no such image (only image files are served)"})
    finally:
        served.close()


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
