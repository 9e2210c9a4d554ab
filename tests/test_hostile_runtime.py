"""Hostile use at run time (issue 21, rows 11-23 and three of row 26): the live preview asked by another site,
SIGTERM during a live run, live options and sources out of bounds, state across inputs and videos, damaged hgb
trees and run configs, superscript digits, and an MLP too large for the machine. Each is one line, a refusal, or
the same result as an honest run."""

from __future__ import annotations

import http.client
import json
import os
import re
import signal
import threading
from email.message import Message
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from helpers import Cli

from handover_cli import __version__
from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.learning import mlp
from handover_cli.learning.inputs import classifier_inputs
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.option_values import make_config
from handover_cli.learning.sklearn_methods import fit_hgb
from handover_cli.loopback import foreign_host, foreign_origin
from handover_cli.schemas import FrameRecord
from handover_cli.stages import extract
from handover_cli.stages import predict_session as session_module
from handover_cli.stages.live import pipeline, sources
from handover_cli.stages.live.preview import Preview
from handover_cli.stages.predict_session import PredictConfig, PredictSession


def _one_error_line(result, code: int = 1) -> str:
    assert result.exit_code == code, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


# --- row 11: the preview answers only this machine's pages -------------------------------------------------------


def _headers(**fields: str) -> Message:
    message = Message()
    for name, value in fields.items():
        message[name.replace("_", "-")] = value
    return message


@pytest.mark.parametrize(
    "host,foreign",
    [
        ("127.0.0.1:8090", False),
        ("localhost:8090", False),
        ("[::1]:8090", False),
        ("127.5.6.7", False),
        ("evil.example:8090", True),
        ("evil.example", True),
        ("127.0.0.1.evil.example", True),
        ("", True),
    ],
)
def test_a_server_on_loopback_answers_only_a_loopback_host(host, foreign):
    assert foreign_host(_headers(Host=host), "127.0.0.1") == (host if foreign else None)
    assert foreign_host(_headers(Host=host), "0.0.0.0") is None  # not on loopback: every name reaches it


@pytest.mark.parametrize(
    "origin,foreign",
    [
        (None, False),
        ("http://127.0.0.1:8090", False),
        ("http://evil.example", True),
        ("http://127.0.0.1:9999", True),
        ("null", True),
        ("http://[::1", True),
    ],
)
def test_an_origin_other_than_the_host_is_foreign(origin, foreign):
    headers = _headers(Host="127.0.0.1:8090", **({"Origin": origin} if origin is not None else {}))
    assert foreign_origin(headers) == (origin if foreign else None)


@pytest.fixture
def preview():
    shown = Preview(0).start()
    shown.show(np.full((20, 30, 3), 200, np.uint8))
    yield shown
    shown.close()


def _get(preview: Preview, path: str, headers: dict[str, str]) -> tuple[int, str, bytes]:
    connection = http.client.HTTPConnection("127.0.0.1", preview.server.server_address[1], timeout=5)
    try:
        connection.putrequest("GET", path, skip_host=True)
        for name, value in headers.items():
            connection.putheader(name, value)
        connection.endheaders()
        response = connection.getresponse()
        body = response.read() if response.status != 200 or path != "/stream.mjpg" else response.read(2)
        return response.status, response.getheader("Content-Type"), body
    finally:
        connection.close()


@pytest.mark.parametrize("path", ["/", "/frame.jpg", "/stream.mjpg"])
@pytest.mark.parametrize(
    "headers,why",
    [
        ({"Host": "evil.example:8090"}, "Host 'evil.example:8090' is not this preview"),
        ({"Host": "127.0.0.1", "Origin": "http://evil.example"}, "requests from http://evil.example are not answered"),
        ({"Host": "127.0.0.1", "Sec-Fetch-Site": "cross-site"}, "the camera is not shown to other sites"),
    ],
    ids=["rebound-host", "foreign-origin", "cross-site"],
)
def test_the_preview_refuses_another_sites_page(preview, path, headers, why):
    status, kind, body = _get(preview, path, headers)
    assert (status, kind, body.decode()) == (403, "text/plain", f"{why}; open {preview.url}\n")


def test_the_preview_still_answers_its_own_page(preview):
    port = preview.server.server_address[1]
    assert _get(preview, "/frame.jpg", {"Host": f"127.0.0.1:{port}"})[:2] == (200, "image/jpeg")
    same_site = {"Host": f"localhost:{port}", "Sec-Fetch-Site": "same-origin", "Origin": f"http://localhost:{port}"}
    assert _get(preview, "/stream.mjpg", same_site)[::2] == (200, b"--")


# --- rows 12-15: live runs ----------------------------------------------------------------------------------------


class _FakePredictor:
    def __init__(self, window: int = 1):
        self.config = SimpleNamespace(threshold=0.5, method="mlp", context=0, window=window)

    def predict_proba(self, records) -> np.ndarray:
        return np.full(len(records), 0.25, dtype=np.float32)


def _write_avi(path: Path, frames: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for index in range(frames):
        writer.write(np.random.default_rng(index).integers(0, 256, (48, 64, 3), dtype=np.uint8))
    writer.release()
    return path


@pytest.fixture
def live_source(cli, monkeypatch, tmp_path):
    """`live_source(video, stop_at=None)`: `predict --source VIDEO -o out.jsonl` with a fake model and perception,
    which sends this process SIGTERM while it works on frame `stop_at`."""

    def perceive(record, rgb, modules=None):
        if record.frame == stop:
            os.kill(os.getpid(), signal.SIGTERM)
        return record

    def invoke(video: Path, stop_at: int | None = None):
        nonlocal stop
        stop = stop_at
        monkeypatch.setattr(pipeline, "load_model", lambda path: _FakePredictor())
        monkeypatch.setattr(extract, "load_modules", lambda config, modules=None, reporter=None: {})
        monkeypatch.setattr(extract, "detect_frame", perceive)
        out = tmp_path / "out.jsonl"
        result = cli("predict", "--source", video, "--model", tmp_path, "-o", out, "--no-features")
        lines = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else None
        return result, lines

    stop = None
    return invoke


def _unhandled(signum, frame):
    raise AssertionError("SIGTERM reached the test: the live run did not handle it")


def test_sigterm_ends_a_live_run_like_ctrl_c_with_the_file_complete(live_source, tmp_path):
    video = _write_avi(tmp_path / "clip.avi", 8)
    before = signal.signal(signal.SIGTERM, _unhandled)  # today's default would end the test run itself
    try:
        result, lines = live_source(video, stop_at=3)
        assert signal.getsignal(signal.SIGTERM) is _unhandled  # the run put the handler back
    finally:
        signal.signal(signal.SIGTERM, before)
    assert result.exit_code == 0, result.output
    assert re.fullmatch(
        r"stopped \(SIGTERM\): 3 frames processed, \d dropped, 0 skipped .*, 0 events; .*\n", result.stderr
    )
    assert [line["frame"] for line in lines] == [0, 1, 2]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["clip.avi", "out.jsonl"]  # no temp left


def test_a_truncated_video_source_is_reported_with_the_frames_that_decode(live_source, tmp_path):
    data = _write_avi(tmp_path / "full.avi", 30).read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) * 7 // 10])
    result, lines = live_source(cut)
    decoded = len(lines)
    assert 0 < decoded < 30
    assert _one_error_line(result, code=4) == (
        f"error: --source {cut}: video is truncated or corrupt: only {decoded} of its 30 frames decode; "
        "the lines of those frames are kept; re-encode it"
    )
    assert [line["frame"] for line in lines] == list(range(decoded))


def test_a_whole_video_source_still_ends_normally(live_source, tmp_path):
    result, lines = live_source(_write_avi(tmp_path / "clip.avi", 6))
    assert result.exit_code == 0 and result.stderr.startswith("source ended: 6 frames processed")
    assert len(lines) == 6


@pytest.mark.parametrize(
    "options,line",
    [
        (("--camera", "0", "--stall-timeout", "1e308"), "error: --stall-timeout 1e308: must be in (0, 86400]"),
        (
            ("--camera", "99999999999999999999"),
            "error: --camera 99999999999999999999: must be a camera index, 0 to 2147483647",
        ),
        (("--camera", "-1"), "error: --camera -1: must be a camera index, 0 to 2147483647"),
    ],
)
def test_live_bounds_are_one_line_before_anything_opens(cli, tmp_path, monkeypatch, options, line):
    monkeypatch.setattr(sources.cv2, "VideoCapture", None)  # nothing may try to open a camera
    result = cli("predict", "--model", tmp_path, *options)
    assert _one_error_line(result) == line


# --- rows 16-17: each input's videos are separate, and a frame's cost does not grow ----------------------------


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """A store and an hgb run on it that looks back: a window of 10 frames over a context of 2."""
    folder = tmp_path_factory.mktemp("run")
    feats = write_store(synthetic_store(3, 20, seed=0), folder / "feats.json")
    result = Cli()("-q", "train", feats, "-o", folder / "run", "--method", "hgb", "--window", "10", "--context", "2")
    assert result.exit_code == 0, result.output
    return feats, folder / "run"


def _lines(result) -> list[dict]:
    assert result.exit_code == 0, result.output
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_the_same_store_twice_gives_the_same_lines_twice(cli, trained):
    feats, run = trained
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


# --- rows 18-20: damaged hgb trees --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hgb_checkpoint() -> dict:
    records = [record for record in synthetic_store(3, 20, seed=0).frames if record.ok]
    return fit_hgb(records, make_config(method="hgb", window=1), Path("."), QUIET).checkpoint()


def _inner_root(parameters: dict) -> int:
    return next(int(root) for root in parameters["roots"] if not parameters["leaf"][root])


def _set(name: str, value):
    def change(parameters: dict) -> None:
        parameters[name][_inner_root(parameters)] = value

    return change


def _cycle(parameters: dict) -> None:
    root = _inner_root(parameters)
    parameters["left"][root] = parameters["right"][root] = root


def _replace(name: str, make):
    def change(parameters: dict) -> None:
        parameters[name] = make(parameters[name])

    return change


def _load_within(path: Path, seconds: float = 20) -> BaseException | None:
    """What loading `path` raised (None: it loaded); fails the test if loading does not end (today's cycle)."""
    outcome: list[BaseException | None] = []

    def load() -> None:
        try:
            load_predictor(path)
            outcome.append(None)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            outcome.append(err)

    worker = threading.Thread(target=load, daemon=True)
    worker.start()
    worker.join(seconds)
    assert outcome, f"loading {path} did not end within {seconds} s"
    return outcome[0]


@pytest.mark.parametrize(
    "change,problem",
    [
        (_cycle, "a split's left child is not a later node of 0..{last}"),
        (_set("right", 10**9), "a split's right child is not a later node of 0..{last}"),
        (_set("left", -1), "a split's left child is not a later node of 0..{last}"),
        (_set("feature", 5000), "a split's feature is not one of the {inputs} inputs 0..{top}"),
        (_set("feature", -1), "a split's feature is not one of the {inputs} inputs 0..{top}"),
        (_replace("value", lambda value: value[:-1]), "value is not {nodes} numbers"),
        (_replace("left", lambda left: left.double()), "left is not {nodes} integers"),
        (_replace("roots", lambda roots: roots[:0]), "roots are not one or more nodes of 0..{last}"),
        (_replace("roots", lambda roots: roots - 1), "roots are not one or more nodes of 0..{last}"),
        (_replace("baseline", lambda baseline: baseline[:0]), "baseline is not 1 numbers"),
    ],
    ids=(
        "cycle child-1e9 child-negative feature-5000 feature-negative value-short left-float roots-empty "
        "root-negative baseline-empty"
    ).split(),
)
def test_a_damaged_tree_is_the_damaged_checkpoint_line(tmp_path, hgb_checkpoint, change, problem):
    parameters = {name: value.clone() for name, value in hgb_checkpoint["parameters"].items()}
    nodes, inputs = len(parameters["leaf"]), len(hgb_checkpoint["feature_names"])
    change(parameters)
    torch.save({**hgb_checkpoint, "parameters": parameters}, tmp_path / "model.pt")
    error = _load_within(tmp_path)
    assert isinstance(error, InputError), error
    words = problem.format(last=nodes - 1, nodes=nodes, inputs=inputs, top=inputs - 1)
    assert (
        str(error)
        == f"{tmp_path / 'model.pt'}: damaged hgb checkpoint (ValueError: hgb trees: {words}); train it again"
    )


def test_the_unchanged_trees_load(tmp_path, hgb_checkpoint):
    torch.save(hgb_checkpoint, tmp_path / "model.pt")
    assert _load_within(tmp_path) is None


# --- row 21: config.json is checked against model.pt ----------------------------------------------------------


def _with_config(trained, tmp_path: Path, change) -> Path:
    _, run = trained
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
        (_recorded("meta.config.object_classes", 7), "meta.config.object_classes is not a list of class names"),
        (_recorded("meta.config.object_classes", [""]), "meta.config.object_classes is not a list of class names"),
        (
            _recorded("train.threshold", "high"),
            "field 'train.threshold': Input should be a valid number, unable to parse string as a number",
        ),
    ],
    ids="not-json not-object other-kind representation no-object-rule window classes empty-class threshold".split(),
)
def test_a_config_json_that_is_damaged_or_disagrees_is_one_line(cli, trained, tmp_path, change, problem):
    feats, _ = trained
    run = _with_config(trained, tmp_path, change)
    result = cli("predict", feats, "-m", run)
    assert _one_error_line(result) == f"error: {run / 'config.json'}: {problem}; {RESTORE}"
    assert result.stdout == ""


def test_a_run_without_config_json_and_an_auto_window_still_predict(cli, trained, tmp_path):
    feats, run = trained
    auto = _with_config(trained, tmp_path, _recorded("train.window", "auto"))
    assert cli("-q", "predict", feats, "-m", auto).exit_code == 0
    (auto / "config.json").unlink()
    assert _lines(cli("-q", "predict", feats, "-m", auto)) == _lines(cli("-q", "predict", feats, "-m", run))


# --- rows 22, 23 and 26: option values ------------------------------------------------------------------------------

DIGITS = "9" * 5000  # more than int() converts


@pytest.mark.parametrize(
    "args,line",
    [
        (("train", "{feats}", "-o", "{tmp}", "--window", "²"), "--window '²': give a number of frames"),
        (("train", "{feats}", "-o", "{tmp}", "--hidden", "64,²"), "--hidden '64,²': give layer sizes"),
        (("train", "{feats}", "-o", "{tmp}", "--window", DIGITS), f"--window '{DIGITS}': give a number of frames"),
        (("train", "{feats}", "-o", "{tmp}", "--hidden", DIGITS), f"--hidden '{DIGITS}': give layer sizes"),
        (("eval", "{feats}", "-o", "{tmp}", "--splits", "²"), "--splits '²': give a number of splits, or loo"),
        (
            ("eval", "{feats}", "-o", "{tmp}", "--splits", "999999999999999"),
            "--splits 999999999999999: must be at most 1000",
        ),
        (
            ("eval", "{feats}", "-o", "{tmp}", "--splits", "-99999999999999"),
            "--splits -99999999999999: must be at least 1",
        ),
        (("train", "{feats}", "-o", "{tmp}", "--weight-decay", "1e308"), "--weight-decay 1e308: must be in [0, 1000]"),
    ],
    ids="window hidden window-5000-digits hidden-5000-digits splits splits-huge splits-negative weight-decay".split(),
)
def test_odd_option_values_are_one_line(cli, trained, tmp_path, args, line):
    feats, _ = trained
    result = cli(*(arg.format(feats=feats, tmp=tmp_path / "out") for arg in args))
    assert _one_error_line(result).startswith(f"error: {line}")
    assert not (tmp_path / "out").exists()


def test_an_mlp_larger_than_the_free_memory_is_refused_before_it_is_built(monkeypatch):
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(method="mlp", hidden=[256, 128], epochs=1)
    monkeypatch.setattr(mlp, "free_memory", lambda device: 16 * 2**20)
    monkeypatch.setattr(mlp, "MLP", None)  # never built
    with pytest.raises(InputError) as caught:
        mlp.fit_mlp(records, config, Path("."), QUIET)
    x, _ = classifier_inputs(records, config)
    need = mlp.training_bytes(mlp.Standardiser.fit(x).transform(x).shape[1], [256, 128], 128)
    assert 8 * 2**20 < need < 16 * 2**20
    assert str(caught.value) == (
        f"--hidden 256,128: training this MLP needs about {need / 2**20:.0f} MiB of memory, more than half of the "
        "16 MiB cpu has free; give smaller layers"
    )


def test_the_memory_estimate_counts_the_weights_adam_and_a_batch():
    widths = [26, 65536, 65536, 1]
    weights = 26 * 65536 + 65536 + 65536 * 65536 + 65536 + 65536 + 1
    assert mlp.training_bytes(26, [65536, 65536], 128) == 4 * (5 * weights + 2 * 4096 * sum(widths))
    assert mlp.training_bytes(26, [65536, 65536], 128) > 80 * 2**30  # what `--hidden 65536,65536` asked for


def test_an_mlp_checkpoint_naming_huge_layers_is_refused_before_they_are_built(tmp_path, monkeypatch):
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    checkpoint = mlp.fit_mlp(records, make_config(method="mlp", hidden=[8], epochs=1), Path("."), QUIET).checkpoint()
    inputs = checkpoint["model_args"]["n_inputs"]
    torch.save({**checkpoint, "model_args": {"n_inputs": inputs, "hidden": [65536, 65536]}}, tmp_path / "model.pt")
    monkeypatch.setattr(mlp, "MLP", None)  # never built
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged mlp checkpoint (ValueError: state_dict.layers.0.weight is not the "
        f"65536 x {inputs} weights model_args.hidden names); train it again"
    )


def test_a_format_that_is_not_a_number_is_damage_not_another_version(tmp_path, hgb_checkpoint):
    torch.save({**hgb_checkpoint, "format": "1"}, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged checkpoint (format '1' is not the format number 1 that handover "
        f"{__version__} writes); train the model again"
    )
