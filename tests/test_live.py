"""The live path (`predict --camera/--source`) with fake sources, a fake clock and fake perception: no camera,
no models. The stepped source delivers frames only when the fake perception asks, so which frame the pipeline
takes next, and every latency, is fixed by the test rather than by the machine's speed."""

from __future__ import annotations

import http.client
import io
import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from email.message import Message
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from helpers import one_error_line, write_video

from handover_cli import api
from handover_cli.config import PredictConfig
from handover_cli.loopback import foreign_host, foreign_origin
from handover_cli.perception import loop as perception_loop
from handover_cli.schemas import LiveOnsetEvent, LivePredictionLine, load_feature_store
from handover_cli.session import classify
from handover_cli.session.classify import PredictSession, TrainedOn
from handover_cli.stages.live import pipeline, sources
from handover_cli.stages.live.pipeline import LiveOptions, run_live
from handover_cli.stages.live.preview import Preview
from handover_cli.stages.live.sources import Captured, Ended, Latest, SourceFault, Stalled
from handover_cli.stages.live.stops import Terminated, sigterm_stops


@pytest.fixture(autouse=True)
def brief_stop(monkeypatch):
    """A fake source blocked in a read (a stall, a Ctrl-C) is left at once instead of after a second."""
    monkeypatch.setattr(sources, "STOP_WAIT", 0.05)


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def numbered(index: int) -> np.ndarray:
    return np.full((24, 32, 3), index % 256, np.uint8)


class SteppedSource:
    """Frame 0 at once, then frames only as `deliver(n)` releases them; `deliver` returns once they are handed
    to the pipeline. After `total` frames, `then`: "end" (read returns None), "block" (a stall), "corrupt", or an
    exception to raise (an unplugged device)."""

    label, name, fps, paced = "--camera 7", "camera7", 30.0, True

    def __init__(self, total: int, kind: str = "file", then="end"):
        self.total, self.kind, self.then = total, kind, then
        self.index = self.ready = 0
        self.promised = 1
        self.closed = False
        self.changed = threading.Condition()

    def read(self):
        with self.changed:
            self.ready = self.index  # every frame returned so far has been handed over
            self.changed.notify_all()
            if self.index >= self.total:
                if self.then == "block":
                    self.changed.wait_for(lambda: self.closed)
                    return None
                if self.then == "corrupt":
                    return np.zeros((0, 4), np.uint8)
                if isinstance(self.then, BaseException):
                    raise self.then
                return None
            self.changed.wait_for(lambda: self.index < self.promised or self.closed)
            if self.closed:
                return None
            self.index += 1
            return numbered(self.index - 1)

    def deliver(self, n: int) -> None:
        with self.changed:
            self.promised += n
            self.changed.notify_all()
            assert self.changed.wait_for(lambda: self.ready >= min(self.promised, self.total), timeout=10)

    def close(self) -> None:
        with self.changed:
            self.closed = True
            self.changed.notify_all()


class FakePredictor:
    """P(handover) by frame index."""

    def __init__(self, probabilities: dict[int, float] | None = None):
        self.config = SimpleNamespace(threshold=0.5, method="mlp", context=0)
        self.probabilities = probabilities or {}

    def predict_proba(self, records) -> np.ndarray:
        return np.array([self.probabilities.get(r.frame, 0.25) for r in records], dtype=np.float32)


def stepping(source: SteppedSource, clock: FakeClock, script: list[int], compute: float = 0.1, stop_at=None):
    """A fake perception taking `compute` s of fake time; while it works on its k-th frame, `script[k]` new
    frames arrive (at its start). Ctrl-C at frame `stop_at`."""
    steps = iter(script)

    def perceive(record, rgb, modules=None):
        if record.frame == stop_at:
            raise KeyboardInterrupt
        assert rgb[0, 0, 0] == record.frame % 256  # the pixels are the frame's
        source.deliver(next(steps, 0))
        clock.advance(compute)
        return record

    return perceive


def run(tmp_path, source, script, options=LiveOptions(), probabilities=None, compute=0.1, stop_at=None):
    clock = FakeClock()
    out = io.StringIO()
    session = PredictSession(FakePredictor(probabilities), PredictConfig(model=tmp_path, features=False), out, None)
    perceive = stepping(source, clock, script, compute, stop_at)
    summary = run_live(source, session, perceive, options, clock=clock)
    return summary, [json.loads(line) for line in out.getvalue().splitlines()]


def test_the_latest_slot_keeps_the_newest_frame_and_counts_the_rest():
    latest = Latest()
    for index in range(5):
        latest.put(Captured(index, numbered(index), 0.0, 0.0, 0.0))
    assert latest.take(0).index == 4
    assert latest.dropped == 4
    with pytest.raises(Stalled):
        latest.take(0)
    latest.end()
    with pytest.raises(Ended):
        latest.take(0)


def test_the_pipeline_takes_the_newest_frame_and_counts_drops(tmp_path):
    source = SteppedSource(total=8)
    summary, lines = run(tmp_path, source, script=[3, 1, 2, 1])
    assert [line["frame"] for line in lines] == [0, 3, 4, 6, 7]
    assert (summary.processed, summary.dropped, summary.skipped) == (5, 3, 0)
    # frame 0 waited for nothing; each later one arrived as the previous frame's 0.1 s of work began
    assert [line["latency_s"] for line in lines] == [0.1, 0.2, 0.2, 0.2, 0.2]
    for line in lines:
        LivePredictionLine.model_validate(line)
        assert line["decided_at"] == pytest.approx(line["captured_at"] + line["latency_s"], abs=1e-5)
    assert summary.line() == (
        "source ended: 5 frames processed, 3 dropped, 0 skipped (older than --max-latency), 0 events; "
        "latency mean 0.180 s, p95 0.200 s"
    )


def test_a_frame_older_than_max_latency_is_skipped_and_counted(tmp_path):
    source = SteppedSource(total=2)
    # frame 1 arrives at the start of frame 0's 1 s of work: 1 s old when its turn comes
    summary, lines = run(tmp_path, source, script=[1], options=LiveOptions(max_latency=0.5), compute=1.0)
    assert [line["frame"] for line in lines] == [0]
    assert (summary.processed, summary.dropped, summary.skipped) == (1, 0, 1)


def test_events_follow_their_frame_in_order_and_events_only_prints_just_them(tmp_path):
    probabilities = {1: 0.75, 2: 0.75, 3: 0.25}
    summary, lines = run(tmp_path, SteppedSource(total=5), script=[1, 1, 1, 1], probabilities=probabilities)
    kinds = [(line.get("event", "frame"), line["frame"]) for line in lines]
    assert kinds == [
        ("frame", 0), ("frame", 1), ("handover_start", 1), ("frame", 2), ("frame", 3), ("handover_end", 3),
        ("frame", 4),
    ]  # fmt: skip
    assert summary.events == 2
    start = lines[2]
    LiveOnsetEvent.model_validate(start)
    assert (start["captured_at"], start["latency_s"]) == (lines[1]["captured_at"], lines[1]["latency_s"])

    options = LiveOptions(events_only=True)
    _, only = run(tmp_path, SteppedSource(total=5), script=[1, 1, 1, 1], options=options, probabilities=probabilities)
    assert [(line["event"], line["frame"]) for line in only] == [("handover_start", 1), ("handover_end", 3)]


def test_keep_events_keeps_a_live_start_with_its_frames_images_when_the_source_ends(tmp_path):
    source, clock, out = SteppedSource(total=5), FakeClock(), io.StringIO()
    config = PredictConfig(model=tmp_path, features=False, keep_events=tmp_path / "kept")
    session = PredictSession(FakePredictor({1: 0.75, 2: 0.75, 3: 0.25}), config, out, None)
    run_live(source, session, stepping(source, clock, [1, 1, 1, 1]), LiveOptions(), clock=clock)
    (path,) = (tmp_path / "kept").glob("*.json")
    assert path.name == "camera7_000001.json"
    clip = load_feature_store(path)
    assert (clip.meta.clip.source, clip.meta.clip.frame) == ("--camera 7", 1)
    # 3 s before and the source ended before 2 s after: every frame, each with its own picture
    assert [record.frame for record in clip.frames] == [0, 1, 2, 3, 4]
    for record in clip.frames:
        image = cv2.imread(str(tmp_path / "kept" / record.file))
        assert abs(int(image[0, 0, 0]) - record.frame) <= 2  # JPEG's rounding


def test_ctrl_c_ends_the_loop_with_a_summary(tmp_path):
    summary, lines = run(tmp_path, SteppedSource(total=4, kind="camera"), script=[1, 1, 1], stop_at=2)
    assert [line["frame"] for line in lines] == [0, 1]
    assert summary.interrupted
    assert summary.line() == (
        "stopped (Ctrl-C): 2 frames processed, 0 dropped, 0 skipped (older than --max-latency), 0 events; "
        "latency mean 0.150 s, p95 0.195 s"
    )


# --- faults and Ctrl-C through the command line ----------------------------------------------------


@pytest.fixture
def live_cli(cli, monkeypatch, tmp_path):
    """`live_cli(source, script, *options)`: `predict --camera 7 -o out.jsonl` on `source` with the fakes
    (source None: the real camera lookup)."""

    def invoke(source, script, *options, stop_at=None):
        clock = FakeClock()
        monkeypatch.setattr(pipeline, "load_model", lambda path: (FakePredictor(), TrainedOn()))
        monkeypatch.setattr(perception_loop, "load_modules", lambda config, modules=None, reporter=None: {})
        monkeypatch.setattr(perception_loop, "detect_frame", stepping(source, clock, script, stop_at=stop_at))
        if source is not None:
            monkeypatch.setattr(pipeline, "open_camera", lambda index: source)
        out = tmp_path / "out.jsonl"
        result = cli("predict", "--camera", "7", "--model", tmp_path, "-o", out, "--no-features", *options)
        lines = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else None
        return result, lines

    return invoke


def test_a_stall_is_one_line_and_the_output_is_complete(live_cli):
    result, lines = live_cli(SteppedSource(total=3, then="block"), [1, 1], "--stall-timeout", "0.2")
    assert result.exit_code == 4
    assert result.stderr == (
        "error: --camera 7: no frame for 0.2 s (--stall-timeout); "
        "check the camera or stream, or raise --stall-timeout\n"
    )
    assert [line["frame"] for line in lines] == [0, 1, 2]


def test_an_unplugged_camera_is_one_line_and_the_output_is_complete(live_cli):
    result, lines = live_cli(SteppedSource(total=2, kind="camera"), [1])
    assert result.exit_code == 4
    assert result.stderr == (
        "error: --camera 7: the camera stopped delivering frames after 2 (unplugged?); reconnect it\n"
    )
    assert [line["frame"] for line in lines] == [0, 1]


@pytest.mark.parametrize(
    ("then", "why"),
    [
        (OSError("device disconnected"), "device disconnected"),
        ("corrupt", "frame 2 is corrupt: shape (0, 4) is not H x W x 3"),
    ],
)
def test_a_failing_or_corrupt_source_is_one_line(live_cli, then, why):
    result, lines = live_cli(SteppedSource(total=2, kind="stream", then=then), [1])
    assert result.exit_code == 4
    assert result.stderr == f"error: --camera 7: failed after 2 frames ({why}); check the camera or stream\n"
    assert [line["frame"] for line in lines] == [0, 1]


def test_ctrl_c_on_the_command_line_exits_cleanly_with_one_summary_line(live_cli):
    result, lines = live_cli(SteppedSource(total=4, kind="camera"), [1, 1, 1], stop_at=2)
    assert result.exit_code == 0
    assert re.fullmatch(
        r"stopped \(Ctrl-C\): 2 frames processed, 0 dropped, 0 skipped \(older than --max-latency\), 0 events; "
        r"latency mean \d+\.\d{3} s, p95 \d+\.\d{3} s\n",
        result.stderr,
    )
    assert [line["frame"] for line in lines] == [0, 1]


def test_a_missing_camera_is_one_line_and_writes_no_output(live_cli, monkeypatch):
    class Closed:
        def __init__(self, index):
            pass

        def isOpened(self):
            return False

    monkeypatch.setattr(sources.cv2, "VideoCapture", Closed)
    result, lines = live_cli(None, [])
    assert result.exit_code == 4
    assert result.stderr == "error: --camera 7: no camera opens at this index; check that it is plugged in and free\n"
    assert lines is None


def test_live_options_are_checked_up_front_in_one_line(cli, tmp_path):
    cases = {
        ("--max-latency", "1"): "error: --max-latency: only for live input; add --camera N or --source URL\n",
        ("--camera", "0", "--source", "a.mp4"): "error: --camera and --source: give one live source, not both\n",
        ("--camera", "0", "--max-latency", "0"): "error: --max-latency 0: must be positive\n",
        ("--camera", "0", "--profile", "turbo"): (
            "error: --profile turbo: unknown profile; choose one of accurate, fast, realtime, yolo\n"
        ),
        ("--camera", "0", "--realtime"): (
            "error: --realtime: plays a --source video file at its own rate; a camera is live already\n"
        ),
    }
    for options, line in cases.items():
        result = cli("predict", "--model", tmp_path, *options)
        assert (result.exit_code, result.stderr) == (1, line), options


# --- the preview -----------------------------------------------------------------------------------


def test_the_preview_serves_the_page_the_newest_frame_and_an_mjpeg_stream():
    preview = Preview(0).start()
    try:
        preview.show(np.full((20, 30, 3), (255, 0, 0), np.uint8))
        page = urllib.request.urlopen(preview.url, timeout=5).read().decode()
        assert '<img id="live" src="/stream.mjpg"' in page
        frame = urllib.request.urlopen(preview.url + "frame.jpg", timeout=5)
        assert frame.headers["Content-Type"] == "image/jpeg"
        assert frame.read()[:2] == b"\xff\xd8"
        with urllib.request.urlopen(preview.url + "stream.mjpg", timeout=5) as stream:
            assert stream.headers["Content-Type"] == "multipart/x-mixed-replace; boundary=handover-frame"
            assert stream.readline() == b"--handover-frame\r\n"
            assert stream.readline() == b"Content-Type: image/jpeg\r\n"
    finally:
        preview.close()


def test_a_busy_preview_port_is_one_line():
    first = Preview(0)
    port = first.server.server_address[1]
    try:
        with pytest.raises(Exception) as err:
            Preview(port)
        assert str(err.value) == (
            f"--preview {port}: cannot listen on 127.0.0.1:{port} (Address already in use); choose another port"
        )
    finally:
        first.server.server_close()


def test_a_file_not_played_in_real_time_gives_every_frame(tmp_path):
    """Without --realtime a file is read as fast as the pipeline takes frames: nothing is dropped."""
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (32, 24))
    for index in range(6):
        writer.write(numbered(index * 40))
    writer.release()
    source = sources.open_stream(str(path))
    assert (source.kind, source.paced, source.name) == ("file", False, "clip")
    out = io.StringIO()
    session = PredictSession(FakePredictor(), PredictConfig(model=tmp_path, features=False), out, None)
    summary = run_live(source, session, lambda record, rgb: (time.sleep(0.01), record)[1], LiveOptions())
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [line["frame"] for line in lines] == list(range(6))
    assert [line["time_s"] for line in lines] == [round(i / 30, 3) for i in range(6)]
    assert summary.dropped == 0


# --- inputs first, and SIGTERM before the first frame ----------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
STOPPED_AT_START = (
    "stopped (SIGTERM): 0 frames processed, 0 dropped, 0 skipped (older than --max-latency), 0 events; "
    "latency mean 0.000 s, p95 0.000 s\n"
)


def _no_model(path):
    raise AssertionError("a model loaded")


def test_an_input_beside_a_live_source_is_one_line_before_any_model_loads(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "load_model", _no_model)
    line = f"{tmp_path}: INPUT is not taken with --camera/--source; give one or the other"
    result = cli("predict", tmp_path, "--camera", "0", "--model", tmp_path)
    assert (result.exit_code, result.stderr) == (1, f"error: {line}\n")


def test_a_missing_source_file_is_refused_before_any_model_loads(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "load_model", _no_model)
    missing = tmp_path / "clip.mp4"
    line = f"--source {missing}: no such video file; give a video file or a stream URL"

    result = cli("predict", "--source", missing, "--model", tmp_path)

    assert (result.exit_code, result.stderr) == (4, f"error: {line}\n")
    with pytest.raises(SourceFault) as raised:
        next(api.live(api.PredictConfig(model=tmp_path), api.LiveOptions(source=str(missing))))
    assert str(raised.value) == line


def test_a_folder_as_source_is_refused_as_a_folder(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "load_model", _no_model)
    result = cli("predict", "--source", tmp_path, "--model", tmp_path)
    line = f"error: --source {tmp_path}: is a folder; give a video file or a stream URL\n"
    assert (result.exit_code, result.stderr) == (4, line)


def test_a_camera_that_does_not_open_leaves_opencvs_warnings_out(capfd):
    """OpenCV's own lines on fd 2 ("can't open camera by index") would come before the one error line."""
    with pytest.raises(SourceFault) as raised:
        sources.open_camera(97)
    assert str(raised.value) == "--camera 97: no camera opens at this index; check that it is plugged in and free"
    assert capfd.readouterr().err == ""


def _unhandled(signum, frame):
    raise AssertionError("SIGTERM reached the test: the live run did not handle it")


def test_a_sigterm_before_the_run_starts_is_held_and_stops_it_as_it_starts(cli, tmp_path, monkeypatch):
    video = write_video(tmp_path / "clip.avi", "MJPG", 4)
    opener = pipeline.source_opener

    def sigterm_meanwhile(*args):  # while the command line still checks its options
        os.kill(os.getpid(), signal.SIGTERM)
        return opener(*args)

    monkeypatch.setattr(pipeline, "source_opener", sigterm_meanwhile)
    monkeypatch.setattr(pipeline, "load_model", _no_model)
    before = signal.signal(signal.SIGTERM, _unhandled)
    try:
        result = cli("predict", "--source", video, "--model", tmp_path, "-o", tmp_path / "out.jsonl")
        assert signal.getsignal(signal.SIGTERM) is _unhandled  # the run put the handler back
    finally:
        signal.signal(signal.SIGTERM, before)
    assert (result.exit_code, result.stderr) == (0, STOPPED_AT_START)
    assert not (tmp_path / "out.jsonl").exists()


def test_sigterm_stops_holds_a_signal_until_armed_then_raises_once():
    before = signal.signal(signal.SIGTERM, _unhandled)
    try:
        with sigterm_stops() as stops:
            os.kill(os.getpid(), signal.SIGTERM)  # held
            with sigterm_stops() as inner:
                assert inner is stops  # the one already set
            with pytest.raises(Terminated):
                stops.arm()
            os.kill(os.getpid(), signal.SIGTERM)  # ignored: the run is ending
        assert signal.getsignal(signal.SIGTERM) is _unhandled
    finally:
        signal.signal(signal.SIGTERM, before)


# A live run whose model takes a minute to load (it says when it begins), on the real command line.
SLOW_LOAD = """
import sys, time
from handover_cli.stages.live import pipeline

def load_model(path):
    print("loading the model", file=sys.stderr, flush=True)
    time.sleep(60)

pipeline.load_model = load_model
from handover_cli.cli import app
app(sys.argv[1:], prog_name="handover")
"""


def test_sigterm_while_the_models_load_ends_with_the_stopped_line(tmp_path):
    video = write_video(tmp_path / "clip.avi", "MJPG", 4)
    argv = ["predict", "--source", str(video), "--model", str(tmp_path), "-o", str(tmp_path / "out.jsonl")]
    run = subprocess.Popen(
        [sys.executable, "-c", SLOW_LOAD, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        ready, _, _ = select.select([run.stderr], [], [], 120)  # the imports take seconds on a busy machine
        assert ready and run.stderr.readline() == "loading the model\n"
        run.send_signal(signal.SIGTERM)
        out, err = run.communicate(timeout=30)
    finally:
        run.kill()
    assert (run.returncode, out, err) == (0, "", STOPPED_AT_START)
    assert not (tmp_path / "out.jsonl").exists()


# --- the preview answers only this machine's pages --------------------------------------------------------------------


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


# --- SIGTERM, truncated sources and bounds ----------------------------------------------------------------------------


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
        monkeypatch.setattr(pipeline, "load_model", lambda path: (FakePredictor(), TrainedOn()))
        monkeypatch.setattr(perception_loop, "load_modules", lambda config, modules=None, reporter=None: {})
        monkeypatch.setattr(perception_loop, "detect_frame", perceive)
        out = tmp_path / "out.jsonl"
        result = cli("predict", "--source", video, "--model", tmp_path, "-o", out, "--no-features")
        lines = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else None
        return result, lines

    stop = None
    return invoke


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
    assert one_error_line(result, code=4) == (
        f"error: --source {cut}: video is truncated or corrupt: only {decoded} of its 30 frames decode; "
        "the lines of those frames are kept; re-encode it"
    )
    assert [line["frame"] for line in lines] == list(range(decoded))


def test_a_whole_video_source_still_ends_normally(live_source, tmp_path):
    result, lines = live_source(_write_avi(tmp_path / "clip.avi", 6))
    assert result.exit_code == 0 and result.stderr.startswith("source ended: 6 frames processed")
    assert len(lines) == 6


def test_a_live_run_reads_the_models_config_json_once(cli, tmp_path, monkeypatch):
    reads = []
    read = classify.run_config
    monkeypatch.setattr(classify, "run_config", lambda run_dir: reads.append(run_dir) or read(run_dir))
    monkeypatch.setattr(classify, "load_predictor", lambda run_dir: FakePredictor())
    monkeypatch.setattr(perception_loop, "load_modules", lambda config, modules=None, reporter=None: {})
    monkeypatch.setattr(perception_loop, "detect_frame", lambda record, rgb, modules=None: record)
    video = _write_avi(tmp_path / "clip.avi", 3)
    result = cli("predict", "--source", video, "--model", tmp_path, "-o", tmp_path / "out.jsonl", "--no-features")
    assert result.exit_code == 0, result.stderr
    assert reads == [tmp_path]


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
    assert one_error_line(result) == line
