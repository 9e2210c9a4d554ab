"""The labeller's HTTP API against a real server on a free port: every bad request gets a 4xx JSON answer,
files outside the dataset folder are never served, and concurrent changes all land on disk; and its POST body,
read straight from bytes: every body is one request (keys once each, label 0, 1 or None) or a 400 whose line is
one of a few, the same for any order of problems the pydantic model finds."""

from __future__ import annotations

import io
import json
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import DIGITS, Served, audit_of, make_dataset, stored_labels, unlabelled
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from handover_cli.config import LabelOptions
from handover_cli.errors import OutputError
from handover_cli.io.images import BROWSER_FORMATS, IMAGE_EXTENSIONS, decode_image
from handover_cli.labels import server as server_module
from handover_cli.labels.book import LabelBook, journal_path
from handover_cli.labels.payloads import ApiError, LabelRequest, label_request
from handover_cli.labels.server import is_loopback, make_server
from handover_cli.stages.label import run_label


@pytest.fixture
def dataset(tmp_path) -> Path:
    (tmp_path / "data").mkdir()
    (tmp_path / "secret.jpg").write_bytes(b"SECRET-BYTES")
    return make_dataset(tmp_path / "data", images=True)


@pytest.fixture
def served(dataset):
    served = Served(dataset)
    yield served
    served.close()


def test_the_page_and_its_static_files(served):
    status, response, body = served.request("GET", "/")
    assert status == 200 and response.getheader("Content-Type") == "text/html; charset=utf-8"
    assert b"/static/app.js" in body
    assert served.request("GET", "/static/app.js")[0] == 200
    assert served.request("GET", "/static/style.css")[0] == 200
    assert served.request("GET", "/static/../server.py")[0] == 404
    assert served.request("HEAD", "/")[0] == 200


def test_frames_and_one_frames_detections(served):
    status, _, body = served.request("GET", "/api/frames")
    assert status == 200
    assert [f["key"] for f in body["frames"]][:3] == ["cam1/0", "cam1/10", "cam1/20"]
    assert body["frames"][0] == {
        "key": "cam1/0", "video": "cam1", "frame": 0, "image": "/files/frames/cam1/cam1_000000.jpg", "label": None,
    }  # fmt: skip
    assert body["has_detections"] is True and len(body["skeleton"]) == 16
    status, _, detail = served.request("GET", "/api/frame?key=cam1/10")
    assert status == 200
    assert (len(detail["objects"]), len(detail["people"]), len(detail["faces"])) == (1, 1, 1)
    assert detail["objects"][0] == {"box": [30.0, 20.0, 44.0, 34.0], "label": "apple", "score": 0.97, "selected": True}
    assert len(detail["people"][0]["keypoints"]) == 17
    assert served.request("GET", "/api/frame?key=cam1%2F20")[2]["key"] == "cam1/20"
    assert served.request("GET", "/api/frame?key=cam9/0")[:1] + (
        served.request("GET", "/api/frame?key=cam9/0")[2],
    ) == (
        404,
        {"error": "unknown frame key 'cam9/0'"},
    )
    assert served.request("GET", "/api/frame")[0] == 400


def test_a_label_change_is_on_disk_when_the_answer_arrives(served, dataset):
    status, _, body = served.post({"keys": ["cam1/0", "cam1/10"], "label": 1})
    assert (status, body) == (200, {"changed": 2, "labels": {"cam1/0": 1, "cam1/10": 1}})
    assert stored_labels(dataset) == unlabelled(cam1_0=1, cam1_10=1)
    assert served.post({"keys": ["cam1/10"], "label": None})[2] == {"changed": 1, "labels": {"cam1/10": None}}
    assert stored_labels(dataset) == unlabelled(cam1_0=1)
    events = audit_of(dataset).events
    assert [(e.key, e.label, e.previous, e.source, e.user) for e in events] == [
        ("cam1/0", 1, None, "browser", "tester"),
        ("cam1/10", 1, None, "browser", "tester"),
        ("cam1/10", None, 1, "browser", "tester"),
    ]


JSON = {"Content-Type": "application/json"}
BAD_REQUESTS = [
    ("POST", "/api/labels", "{not json", JSON, 400, "body is not valid JSON"),
    ("POST", "/api/labels", b"\xff\xfe", JSON, 400, "body is not valid JSON"),
    ("POST", "/api/labels", "[1, 2]", JSON, 400, 'body must be an object {"keys": [...], "label": 0|1|null}'),
    ("POST", "/api/labels", '{"keys": ["cam1/0"], "label": 1, "x": 2}', JSON, 400, "unknown field: x"),
    ("POST", "/api/labels", '{"keys": ["cam1/0"]}', JSON, 400, 'give both "keys" and "label" (null clears)'),
    ("POST", "/api/labels", '{"keys": ["cam9/0"], "label": 1}', JSON, 400, "unknown frame key: cam9/0"),
    ("POST", "/api/labels", '{"keys": ["cam1/0"], "label": 7}', JSON, 400, '"label" must be 0, 1 or null, got 7'),
    ("POST", "/api/labels", '{"keys": ["cam1/0"], "label": true}', JSON, 400, '"label" must be 0, 1 or null, got true'),
    ("POST", "/api/labels", '{"keys": ["cam1/0"], "label": "1"}', JSON, 400, '"label" must be 0, 1 or null, got "1"'),
    ("POST", "/api/labels", '{"keys": "cam1/0", "label": 1}', JSON, 400, '"keys" must be a non-empty list'),
    ("POST", "/api/labels", '{"keys": [], "label": 1}', JSON, 400, '"keys" must be a non-empty list'),
    ("POST", "/api/labels", '{"keys": [3], "label": 1}', JSON, 400, '"keys" must be a non-empty list'),
    (
        "POST",
        "/api/labels",
        '{"keys": ["cam1/0"], "label": 1}',
        {"Content-Type": "text/plain"},
        415,
        "application/json",
    ),
    ("POST", "/api/labels", None, JSON, 411, "send a Content-Length"),
    ("POST", "/api/labels", None, {**JSON, "Content-Length": "10000000"}, 413, "over the 1048576 limit"),
    ("POST", "/api/labels", None, {**JSON, "Content-Length": "-3"}, 400, "is not a number"),
    ("POST", "/api/labels", "{}", {**JSON, "Origin": "http://evil.example"}, 403, "may not change labels"),
    ("GET", "/api/frames", None, {"Host": "evil.example"}, 403, "is not this labeller"),
    ("GET", "/api/labels", None, {}, 405, "GET is not allowed on /api/labels"),
    ("PUT", "/api/labels", "{}", JSON, 405, "PUT is not allowed"),
    ("DELETE", "/", None, {}, 405, "DELETE is not allowed on /"),
    ("BREW", "/", None, {}, 405, "Unsupported method"),
    ("POST", "/", "{}", JSON, 405, "POST is not allowed on /"),
    ("GET", "/nowhere", None, {}, 404, "no such page: /nowhere"),
]


@pytest.mark.parametrize("method,path,body,headers,status,message", BAD_REQUESTS)
def test_a_bad_request_gets_a_4xx_json_message_and_changes_nothing(
    served, dataset, method, path, body, headers, status, message
):
    before = dataset.read_bytes()
    got, response, answer = served.request(method, path, body, headers)
    assert got == status
    assert response.getheader("Content-Type") == "application/json"
    assert message in answer["error"]
    assert dataset.read_bytes() == before
    assert served.request("GET", "/api/frames")[0] == 200  # still serving


@pytest.mark.parametrize("host", ["localhost", "LocalHost", "127.0.0.1", "127.0.0.2", "[::1]"])
def test_any_loopback_host_reaches_a_loopback_labeller(served, host):
    # Host names are case-insensitive, and all of 127.0.0.0/8 is this machine: none of them a rebound DNS name.
    status, _, answer = served.request("GET", "/api/frames", None, {"Host": f"{host}:{served.server.port}"})
    assert (status, answer["title"]) == (200, "feats.json")


@pytest.mark.parametrize(
    "host,loopback",
    [
        ("localhost", True), ("LOCALHOST", True), ("127.0.0.1", True), ("127.9.9.9", True), ("::1", True),
        ("0.0.0.0", False), ("::", False), ("192.168.1.5", False), ("localhost.evil.example", False),
        ("evil.example", False), ("127.1", False), ("", False),
    ],
)  # fmt: skip
def test_is_loopback(host, loopback):
    assert is_loopback(host) is loopback


@pytest.fixture
def with_links(dataset):
    frames = dataset.parent / "frames"
    os.symlink(dataset.parent.parent / "secret.jpg", frames / "outside.jpg")
    os.symlink(dataset.parent.parent, frames / "up")
    return dataset


@pytest.mark.parametrize(
    "path,status",
    [
        ("/files/frames/cam1/cam1_000000.jpg", 200),
        ("/files/../secret.jpg", 404),
        ("/files/frames/../../secret.jpg", 404),
        ("/files/%2e%2e/secret.jpg", 404),
        ("/files/%2E%2E/%2E%2E/secret.jpg", 404),
        ("/files/frames%2fcam1%2fcam1_000000.jpg", 404),
        ("/files/%2fetc%2fpasswd.jpg", 404),
        ("/files//etc/hostname.jpg", 404),
        ("/files/frames/cam1/..%5c..%5csecret.jpg", 404),
        ("/files/%00.jpg", 404),
        ("/files/%ff.jpg", 404),
        ("/files/frames/outside.jpg", 404),  # not a frame of the dataset
        ("/files/frames/up/secret.jpg", 404),
        ("/files/feats.json", 404),
        ("/files/labels.json", 404),
        ("/files/frames/cam1/missing.jpg", 404),
    ],
)
def test_only_images_inside_the_dataset_folder_are_served(with_links, served, path, status):
    got, response, body = served.request("GET", path)
    assert got == status
    if status == 200:
        assert response.getheader("Content-Type") == "image/jpeg"
        assert body[:2] == b"\xff\xd8"
    else:
        assert "error" in body and "SECRET" not in json.dumps(body)


def test_a_frame_whose_file_leads_outside_the_folder_is_refused(dataset):
    frame = dataset.parent / "frames" / "cam1" / "cam1_000010.jpg"
    frame.unlink()
    os.symlink(dataset.parent.parent / "secret.jpg", frame)
    served = Served(dataset)
    try:
        status, _, body = served.request("GET", "/files/frames/cam1/cam1_000010.jpg")
    finally:
        served.close()
    assert (status, body) == (403, {"error": "outside the dataset folder"})


def test_every_image_type_extract_reads_is_served_as_a_browser_shows_it(tmp_path):
    """TIFF and the PNM family as PNG (browsers do not show them), the rest as they are; the pixels are those the
    models see."""
    folder = tmp_path / "frames"
    (folder / "cam").mkdir(parents=True)
    pixels = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    for index, suffix in enumerate(sorted(IMAGE_EXTENSIONS)):
        image = Image.fromarray(pixels[..., 0] if suffix == ".pgm" else pixels)
        image.save(folder / "cam" / f"cam_{index:06d}{suffix}")
    served = Served(folder)
    try:
        answers = {entry.image: served.request("GET", f"/files/{entry.image}") for entry in served.book.entries}
    finally:
        served.close()
    assert {Path(name).suffix for name in answers} == IMAGE_EXTENSIONS
    for name, (status, response, body) in answers.items():
        kind = response.getheader("Content-Type")
        assert status == 200 and kind in BROWSER_FORMATS.values(), (name, status, kind)
        shown = np.asarray(Image.open(io.BytesIO(body)).convert("RGB"))
        assert np.array_equal(shown, decode_image((folder / name).read_bytes()).rgb), name
        if Path(name).suffix in {".tif", ".tiff", ".ppm", ".pgm", ".pnm"}:
            assert kind == "image/png", name


def test_an_unchanged_image_answers_304(served):
    _, response, _ = served.request("GET", "/files/frames/cam1/cam1_000000.jpg")
    etag = response.getheader("ETag")
    assert served.request("GET", "/files/frames/cam1/cam1_000000.jpg", headers={"If-None-Match": etag})[0] == 304


def test_concurrent_changes_all_land_and_stay_consistent(served, dataset):
    keys = list(unlabelled())
    results = []

    def label(key, value):
        results.append(served.post({"keys": [key], "label": value})[0])

    threads = [threading.Thread(target=label, args=(key, i % 2)) for i, key in enumerate(keys)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == [200] * len(keys)
    assert stored_labels(dataset) == {key: i % 2 for i, key in enumerate(keys)}
    assert sorted(e.key for e in audit_of(dataset).events) == sorted(keys)


def test_changes_made_meanwhile_from_the_command_line_are_picked_up(served, dataset):
    assert served.post({"keys": ["cam1/0"], "label": 1})[0] == 200
    run_label(dataset, LabelOptions(video=["cam2=0"]))
    frames = {f["key"]: f["label"] for f in served.request("GET", "/api/frames")[2]["frames"]}
    assert frames == unlabelled(cam1_0=1, cam2_0=0, cam2_10=0, cam2_20=0, cam2_30=0)
    assert served.post({"keys": ["cam1/50"], "label": 1})[0] == 200
    assert stored_labels(dataset) == unlabelled(cam1_0=1, cam1_50=1, cam2_0=0, cam2_10=0, cam2_20=0, cam2_30=0)


def test_a_frames_folder_saves_to_its_labels_json_and_resumes(dataset):
    frames = dataset.parent / "frames"
    served = Served(frames)
    try:
        body = served.request("GET", "/api/frames")[2]
        assert body["has_detections"] is False
        assert body["frames"][0]["image"] == "/files/cam1/cam1_000000.jpg"
        assert served.request("GET", "/api/frame?key=cam1/10")[2]["objects"] == []
        assert served.post({"keys": ["cam1/0", "cam1/10"], "label": 0})[0] == 200
    finally:
        served.close()
    assert LabelBook.open(frames).labels == unlabelled(cam1_0=0, cam1_10=0)
    assert not (dataset.parent / "labels.json").exists()


def test_a_port_in_use_is_one_clear_error(served):
    with pytest.raises(OutputError) as err:
        make_server(served.book, port=served.server.port)
    assert str(err.value) == (
        f"cannot listen on 127.0.0.1:{served.server.port} (Address already in use); "
        "choose another --port (0 picks a free one)"
    )


def test_a_host_not_of_this_machine_is_one_clear_error_naming_host(served):
    """192.0.2.1 (TEST-NET-1) is no address of this machine: the fix is --host, not --port."""
    with pytest.raises(OutputError) as err:
        make_server(served.book, host="192.0.2.1", port=0)
    assert str(err.value) == (
        "cannot listen on 192.0.2.1:0 (Cannot assign requested address); "
        "choose another --host (a name or address of this machine)"
    )


def test_serve_prints_the_url_on_stdout_and_stops_cleanly(cli, dataset, monkeypatch):
    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(server_module.LabellerServer, "serve_forever", interrupted)
    result = cli("label", dataset, "--serve", "--port", "0")
    assert result.exit_code == 0
    assert result.stdout.startswith("http://127.0.0.1:") and result.stdout.endswith("/\n")
    assert "every change was saved when it was made" in result.stderr


def test_serving_on_any_loopback_address_gives_no_warning(cli, dataset, monkeypatch):
    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(server_module.LabellerServer, "serve_forever", interrupted)
    result = cli("label", dataset, "--serve", "--port", "0", "--host", "127.0.0.2")
    assert result.exit_code == 0 and result.stdout.startswith("http://127.0.0.2:")
    assert "anyone who can reach this machine" not in result.stderr


def test_a_legacy_store_finds_its_images_with_frames_and_saves_to_the_new_store(dataset):
    legacy = dataset.parent / "authors.json"
    legacy.write_text(json.dumps([{"video_name": "cam1", "frame": 10, "label": 1}, {"video_name": "cam2", "frame": 0}]))
    out = dataset.parent / "labelled" / "feats.json"
    served = Served(legacy, output=out, frames=dataset.parent / "frames")
    try:
        frames = served.request("GET", "/api/frames")[2]["frames"]
        assert [(f["key"], f["image"], f["label"]) for f in frames] == [
            ("cam1/10", "/files/cam1/cam1_000010.jpg", 1),
            ("cam2/0", "/files/cam2/cam2_000000.jpg", None),
        ]
        assert served.request("GET", "/files/cam2/cam2_000000.jpg")[0] == 200
        assert served.post({"keys": ["cam2/0"], "label": 0})[0] == 200
    finally:
        served.close()
    assert stored_labels(out) == {"cam1/10": 1, "cam2/0": 0}
    assert json.loads(legacy.read_text())[1] == {"video_name": "cam2", "frame": 0}


# --- hostile request bodies, and served files checked by their target and never to another site -----------------------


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
    run_label(with_images, LabelOptions(video=["cam1=1"]))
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
    run_label(folder, LabelOptions(video=["cam=1"]))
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


# --- the POST body, read by labels.payloads.label_request straight from bytes: one request or one of a few 400 lines


NOT_AN_OBJECT = 'body must be an object {"keys": [...], "label": 0|1|null}'


BOTH = 'give both "keys" and "label" (null clears)'


KEYS = '"keys" must be a non-empty list of frame keys (strings)'


def problem(body: str) -> tuple[int, str]:
    with pytest.raises(ApiError) as err:
        label_request(body.encode())
    return err.value.status, err.value.message


@pytest.mark.parametrize(
    "body,message",
    [
        ("[1, 2]", NOT_AN_OBJECT),
        ("null", NOT_AN_OBJECT),
        ('{"keys": ["a"], "label": 1, "x": 2}', "unknown field: x"),
        ('{"zz": 1, "keys": 3, "aa": 2}', "unknown fields: aa, zz"),  # before the missing label and the bad keys
        ('{"keys": ["a"]}', BOTH),
        ('{"label": 1}', BOTH),
        ("{}", BOTH),
        ('{"keys": "a", "label": 7}', KEYS),  # keys before label
        ('{"keys": [], "label": 1}', KEYS),
        ('{"keys": ["a", 3], "label": 1}', KEYS),
        ('{"keys": ["a"], "label": 7}', '"label" must be 0, 1 or null, got 7'),
        ('{"keys": ["a"], "label": true}', '"label" must be 0, 1 or null, got true'),
        ('{"keys": ["a"], "label": false}', '"label" must be 0, 1 or null, got false'),
        ('{"keys": ["a"], "label": "1"}', '"label" must be 0, 1 or null, got "1"'),
        ('{"keys": ["a"], "label": [1]}', '"label" must be 0, 1 or null, got [1]'),
        ('{"keys": ["a"], "label": NaN}', '"label" must be 0, 1 or null, got NaN'),
    ],
)
def test_a_bad_body_is_a_400_with_one_exact_line(body, message):
    assert problem(body) == (400, message)


def test_a_request_names_each_frame_once_in_order_and_takes_a_whole_float_label():
    assert label_request(b'{"keys": ["b", "a", "b"], "label": null}') == LabelRequest(keys=["b", "a"], label=None)
    assert label_request(b'{"label": 1.0, "keys": ["a"]}').label == 1


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


BODIES = JSON_VALUES | st.fixed_dictionaries({"keys": JSON_VALUES, "label": JSON_VALUES}, optional={"x": JSON_VALUES})


@settings(max_examples=300, deadline=None)
@given(BODIES)
def test_any_json_body_is_a_request_or_one_known_line(body):
    try:
        request = label_request(json.dumps(body).encode())
    except ApiError as err:
        assert err.status == 400
        assert err.message in (NOT_AN_OBJECT, BOTH, KEYS) or err.message.startswith(
            ("unknown field: ", "unknown fields: ", '"label" must be 0, 1 or null, got ')
        )
    else:
        assert request.label in (0, 1, None) and type(request.label) is not bool
        assert request.keys == list(dict.fromkeys(body["keys"])) and set(body) == {"keys", "label"}
