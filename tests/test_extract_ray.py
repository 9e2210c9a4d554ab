"""`extract --ray`: the store of a Ray run is a local run's, through worker deaths and a killed driver; and what
a cluster does to the command (token authentication, a pool larger than the CPUs, Ray's own news) stays in one
line on stderr, with stdout the one-line summary.

One cluster, as `ray start --head` makes one (2 CPUs, token authentication on, as Ray 2.60 turns it on for a
head where a token exists), serves every test of the module, this process as its driver: starting one costs
seconds. Commands that must see the terminal run in a subprocess driver (`run_cli`).
"""

from __future__ import annotations

import functools
import importlib.util
import io
import json
import logging
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from fake_perception import CONFIG, FakeModule, fake_modules, fake_objects, frames_of, make_frames
from helpers import assert_same_records
from PIL import Image
from rich.console import Console

from handover_cli.console import Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.schemas import load_feature_store
from handover_cli.stages.extract import ExtractConfig, RayOptions, extract, extract_on_ray, ray_connect, ray_runner
from handover_cli.stages.extract.ray_runner import RayRunner, fit_pool, fit_workers
from handover_cli.stages.extract.resume import sidecar_path

ROOT = Path(__file__).resolve().parents[1]
SHADES = (10, 20, 30, 40, 50, 60, 70, 80)
# The workers import these tests' fakes (pickled by reference), so they need the tests on their path.
TEST_PATH = os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])
AUTH_ENV = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")


@dataclass(frozen=True)
class Cluster:
    address: str  # HOST:PORT of its GCS
    client: str  # ray://HOST:PORT of its Ray Client server
    temp: Path  # its --temp-dir: session_latest/logs/ holds every Ray process's log

    def client_server_logs(self) -> str:
        """The end of each Ray Client server log, for a failure message: why it could not serve a driver."""
        logs = sorted((self.temp / "session_latest" / "logs").glob("ray_client_server*"))
        return "".join(f"\n--- {log.name}:\n{log.read_text(errors='replace')[-2000:]}" for log in logs)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_until(ready, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not ready() and time.monotonic() < deadline:
        time.sleep(0.2)


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    token = secrets.token_hex(32)
    temp = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))  # short: Ray's socket paths must fit in 107 bytes
    port, client_port, agent_port = _free_port(), _free_port(), _free_port()
    log = temp / "head.log"
    command = [
        str(Path(sys.executable).with_name("ray")), "start", "--head", "--block", f"--port={port}",
        f"--ray-client-server-port={client_port}", f"--dashboard-agent-listen-port={agent_port}", "--num-cpus=2",
        "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}",
    ]  # fmt: skip
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token, "PYTHONPATH": TEST_PATH}
    env["RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S"] = "90"  # a driver's server starts in 20-50 s on 2 loaded cores
    with log.open("w") as out:
        head = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_until(lambda: head.poll() is not None or "Ray runtime started" in log.read_text(), 120)
        if "Ray runtime started" not in log.read_text():
            pytest.fail(f"ray start --head did not start: {log.read_text()[-3000:]}")
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("RAY_AUTH_MODE", "token")
            patch.setenv("RAY_AUTH_TOKEN", token)
            patch.setenv("PYTHONPATH", TEST_PATH)
            # Ray read RAY_AUTH_MODE when it was imported; re-read it, as Ray does when it turns auth on itself.
            ray._raylet.Config.initialize("")
            ray.init(address=f"127.0.0.1:{port}", logging_level=logging.WARNING, log_to_driver=False)
            yield Cluster(f"127.0.0.1:{port}", f"ray://127.0.0.1:{client_port}", temp)
            ray.shutdown()
        ray._raylet.Config.initialize("")
    finally:
        head.terminate()  # `ray start --block` stops what it started
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(temp, ignore_errors=True)


class DiesOnce(FakeModule):
    """The object module, whose worker process exits in its first call of the whole test (a marker file)."""

    def __init__(self, marker: str):
        super().__init__("object", fake_objects)
        self.marker = marker

    def __call__(self, images):
        if not os.path.exists(self.marker):
            Path(self.marker).touch()
            os._exit(1)
        return super().__call__(images)


class Slow(FakeModule):
    def __call__(self, images):
        time.sleep(0.3)
        return super().__call__(images)


def dying_modules(marker: str):
    return lambda config: {**fake_modules(), "object": DiesOnce(marker)}


def slow_modules(config):
    return {**fake_modules(), "object": Slow("object", fake_objects)}


def fakes(config):
    return fake_modules()


def run_cli(modules: str, argv: list[str]) -> None:
    """Entry point of a subprocess driver: the real command line, its Ray workers on this module's fakes."""
    from handover_cli.cli import app
    from handover_cli.stages.extract import ray_runner

    chosen = {"fakes": fakes, "slow": slow_modules}.get(modules) or dying_modules(modules)
    # the options --ray gives, built by ray_runner.ray_options
    ray_runner.RayOptions = functools.partial(RayOptions, modules=chosen, block_size=1)
    app(argv, prog_name="handover")


def _driver(function: str, *args, env: dict | None = None, **popen) -> subprocess.Popen:
    """`test_extract_ray.<function>(*args)` in a subprocess, its stdout and stderr piped apart."""
    # Ctrl-C as in a terminal: a job started in the background by a script inherits SIGINT ignored (as a CI
    # runner may start the suite), and Python then keeps ignoring it.
    script = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"import sys; sys.path[:0] = [{str(ROOT / 'tests')!r}]\n"
        f"import test_extract_ray\ntest_extract_ray.{function}(*{args!r})\n"
    )
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
    return subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=env, **pipes, **popen)


def drive(frames_dir: str, output: str, address: str) -> None:
    """Entry point of the driver the test kills: a slow Ray run connected to the test's Ray."""
    options = RayOptions(address=address, workers=2, block_size=1, modules=slow_modules)
    extract_on_ray([Path(frames_dir)], Path(output), CONFIG, options)


def _wait_for_blocks(driver: subprocess.Popen, sidecar: Path, blocks: int) -> None:
    """Until the driver's sidecar holds `blocks` finished blocks (after its header line)."""
    _wait_until(
        lambda: driver.poll() is not None or sidecar.exists() and len(sidecar.read_text().splitlines()) > blocks, 60
    )


# Before the first test that starts the module's cluster, whose ray.init stays in this process until the end.
def test_a_ray_client_address_where_nothing_listens_is_one_line(cli, tmp_path, closed_port):
    pytest.importorskip("ray")
    frames_dir = make_frames(tmp_path, shades=(10,))
    address = f"ray://127.0.0.1:{closed_port}"
    result = cli("extract", frames_dir, "-o", tmp_path / "f.json", "--ray", address)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: --ray {address}: nothing answers at 127.0.0.1:{closed_port} (Connection refused); start the "
        "cluster (`ray start --head`) or check the address\n",
    )


def test_an_address_with_a_port_that_is_no_number_is_one_line(cli, tmp_path):
    pytest.importorskip("ray")
    frames_dir = make_frames(tmp_path, shades=(10,))
    result = cli("extract", frames_dir, "-o", tmp_path / "f.json", "--ray", "10.0.0.5:63a9")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: --ray 10.0.0.5:63a9: give HOST:PORT, e.g. 10.0.0.5:6379, or ray://HOST:10001\n",
    )


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
def test_ray_store_equals_the_local_store_on_standin_weights(tmp_path, standin_torch_home, ray_cluster, astronaut_path):
    """Textured frames (crops of the astronaut), so that the stand-ins' detections are not near-ties; compared as
    sets within float32's tolerance, since a Ray worker's threads need not sum in the local run's order."""
    frames_dir = tmp_path / "frames" / "clip"
    frames_dir.mkdir(parents=True)
    astronaut = Image.open(astronaut_path).convert("RGB")
    for i, left in enumerate((0, 160)):
        astronaut.crop((left, 0, left + 320, 240)).resize((96, 72)).save(frames_dir / f"clip_{i:06d}.png")
    (frames_dir / "clip_000009.png").write_bytes(b"not an image")
    config = ExtractConfig(
        device="cpu", precision="fp32", batch_size=2, workers=1, min_size=64, max_size=96, object_classes=["any"],
        object_score=0.6, person_score=0.6, face_prob=0.5,
    )  # fmt: skip
    local = extract([frames_dir.parent], tmp_path / "local.json", config)
    on_ray = extract_on_ray([frames_dir.parent], tmp_path / "ray.json", config, RayOptions(workers=1, block_size=2))
    records = load_feature_store(tmp_path / "ray.json").frames
    assert_same_records(
        records, load_feature_store(tmp_path / "local.json").frames, object_score=0.05, person_score=0.6
    )
    # Random weights, low thresholds: something to compare (about 15 objects, 2-4 people and a face per frame).
    assert all(r.object_detection.pred_boxes and r.keypoint_detection.pred_boxes for r in records[:2])
    assert records[-1].status.startswith("error: ")
    fields = ("frames", "ok", "failed", "no_person", "no_object", "no_face", "device", "precision")
    assert [getattr(on_ray, f) for f in fields] == [getattr(local, f) for f in fields]
    assert not sidecar_path(tmp_path / "ray.json").exists()


@pytest.mark.slow  # about 35 s on 2 cores: MediaPipe's graphs start in the actor and in this process
@pytest.mark.skipif(importlib.util.find_spec("mediapipe") is None, reason="mediapipe is not installed")
def test_realtime_with_hands_on_ray_is_the_local_store(tmp_path, ray_cluster, corsmal_dir):
    """MediaPipe (pose and --hands, protobuf as pinned) in Ray's workers beside Ray: two frames of the real
    handover, after its start, give the local run's store: the same hands, world keypoints and hand points."""
    frames_dir = tmp_path / "frames" / "clip"
    frames_dir.mkdir(parents=True)
    video = cv2.VideoCapture(str(corsmal_dir / "s0_fi0_fu0_b0_l0_c1.mp4"))
    for index in range(77):
        ok, image = video.read()
        if ok and index in (60, 70):
            cv2.imwrite(str(frames_dir / f"clip_{index:06d}.png"), image)
    video.release()
    config = ExtractConfig(device="cpu", profile="realtime", hands=True, object_score=0.5, person_score=0.5)
    extract([frames_dir.parent], tmp_path / "local.json", config)
    extract_on_ray([frames_dir.parent], tmp_path / "ray.json", config, RayOptions(workers=1, block_size=1))
    local, on_ray = (load_feature_store(tmp_path / f"{name}.json").frames for name in ("local", "ray"))
    assert [record.key for record in on_ray] == [record.key for record in local] == ["clip/60", "clip/70"]
    for mine, theirs in zip(on_ray, local, strict=True):
        people, expected = mine.keypoint_detection, theirs.keypoint_detection
        assert [hand.side for hand in people.hands] == [hand.side for hand in expected.hands] == ["right"]
        np.testing.assert_allclose(people.hands[0].landmarks, expected.hands[0].landmarks, atol=1e-3)
        np.testing.assert_allclose(people.world_keypoints, expected.world_keypoints, atol=1e-5)
        np.testing.assert_allclose(people.hand_points, expected.hand_points, atol=1e-3)


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
def test_a_worker_that_dies_has_its_frames_redone(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES)
    marker = tmp_path / "died"
    options = RayOptions(workers=2, block_size=2, modules=dying_modules(str(marker)))
    summary = extract_on_ray([frames_dir], tmp_path / "ray.json", CONFIG, options)
    assert marker.exists()
    extract([frames_dir], tmp_path / "local.json", CONFIG, modules=fake_modules())
    assert frames_of(tmp_path / "ray.json") == frames_of(tmp_path / "local.json")
    assert (summary.frames, summary.resumed) == (len(SHADES), 0)


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
def test_a_worker_that_dies_too_often_is_one_line_and_resumable(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:4])
    marker = tmp_path / "died"
    options = RayOptions(workers=1, block_size=4, max_restarts=0, modules=dying_modules(str(marker)))
    with pytest.raises(OutputError) as err:
        extract_on_ray([frames_dir], tmp_path / "ray.json", CONFIG, options)
    assert str(err.value) == (
        "ray: a worker died on the block from frame clip/0 (restarts allowed: 0); "
        "the finished frames are kept: run the same command to resume"
    )
    assert sidecar_path(tmp_path / "ray.json").exists()


@pytest.mark.slow  # a driver killed and run again, each starting its Ray workers: ~20 s on 2 cores
def test_a_killed_driver_resumes_on_ray_to_the_same_store(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES)
    output = tmp_path / "ray.json"
    driver = _driver("drive", str(frames_dir), str(output), ray_cluster.address)
    _wait_for_blocks(driver, sidecar_path(output), 2)
    driver.send_signal(signal.SIGKILL)
    assert driver.wait() == -signal.SIGKILL, driver.stderr.read()
    assert not output.exists()
    summary = extract_on_ray([frames_dir], output, CONFIG, RayOptions(workers=2, modules=fakes))
    assert 2 <= summary.resumed < len(SHADES)
    extract([frames_dir], tmp_path / "local.json", CONFIG, modules=fake_modules())
    assert frames_of(output) == frames_of(tmp_path / "local.json")


def test_without_ray_the_option_says_how_to_install_it(tmp_path, cli, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    frames_dir = make_frames(tmp_path, shades=(10,))
    result = cli("extract", frames_dir, "-o", tmp_path / "f.json", "--ray", "local")
    assert result.exit_code == 1
    assert result.stderr == (
        "error: --ray needs Ray, which is not installed: pip install 'handover-cli[ray]' "
        "(or pip install 'ray[client]==2.60.0')\n"
    )


def _noticed(run) -> list[str]:
    """What `run(reporter)` tells the user, line by line."""
    out = io.StringIO()
    run(Reporter(console=Console(file=out, width=200)))
    return [line for line in out.getvalue().splitlines() if line.startswith("ray: ")]


@pytest.mark.slow  # three workers start on two CPUs: ~15 s
def test_more_workers_than_cpus_share_them_instead_of_waiting_for_ever(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:6])
    options = RayOptions(workers=3, block_size=1, modules=fakes)
    notices: list[str] = []
    # Each of 3 workers asked for 2 // 3 -> 1 CPU of the cluster's 2: the third was never placed, and the run hung.
    run = threading.Thread(
        target=lambda: notices.extend(
            _noticed(lambda r: extract_on_ray([frames_dir], tmp_path / "ray.json", CONFIG, options, reporter=r))
        ),
        daemon=True,
    )
    run.start()
    run.join(120)
    assert not run.is_alive(), "3 workers on 2 CPUs: the run never finished"
    assert notices == ["ray: 3 workers on cpu (fp32, 0.6666 CPUs each), 6 blocks of 1 frame"]
    assert len(frames_of(tmp_path / "ray.json")) == 6


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
def test_a_short_plan_is_one_block_of_its_frames_on_one_worker(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:2])
    config = CONFIG.model_copy(update={"batch_size": 4})
    options = RayOptions(workers=2, modules=fakes)
    notices = _noticed(lambda r: extract_on_ray([frames_dir], tmp_path / "ray.json", config, options, reporter=r))
    assert notices == ["ray: 1 worker on cpu (fp32, 2 CPUs each), 1 block of 2 frames"]


def _without_token() -> dict:
    return {name: value for name, value in os.environ.items() if name not in AUTH_ENV}


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
def test_a_token_cluster_without_the_token_is_one_line_saying_what_to_set(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:1])
    argv = ["extract", str(frames_dir), "-o", str(tmp_path / "f.json"), "--ray", ray_cluster.address]
    driver = _driver("run_cli", "fakes", argv, env=_without_token())
    out, err = driver.communicate(timeout=90)
    assert (driver.returncode, out) == (1, "")
    assert err == (
        f"error: --ray {ray_cluster.address}: the cluster asks for a Ray token (token authentication); set "
        "RAY_AUTH_MODE=token, with the head's token (`ray get-auth-token` there) in RAY_AUTH_TOKEN or "
        "~/.ray/auth_token\n"
    )


@pytest.mark.slow  # on the module's Ray cluster: every test of it runs under `make test-slow`
@pytest.mark.parametrize(
    "token, line",
    [
        ("wrong", "the cluster refused this driver's Ray token; use the head's token"),
        (None, "RAY_AUTH_MODE=token, but no Ray token is set here; put the head's token"),
    ],
    ids=["wrong-token", "no-token"],
)
def test_token_mode_with_a_wrong_or_no_token_is_one_line(tmp_path, ray_cluster, token, line):
    frames_dir = make_frames(tmp_path, shades=SHADES[:1])
    argv = ["extract", str(frames_dir), "-o", str(tmp_path / "f.json"), "--ray", ray_cluster.address]
    env = _without_token() | {"RAY_AUTH_MODE": "token", "HOME": str(tmp_path)}  # no ~/.ray/auth_token there
    driver = _driver("run_cli", "fakes", argv, env=env | ({"RAY_AUTH_TOKEN": token} if token else {}))
    out, err = driver.communicate(timeout=90)
    assert (driver.returncode, out) == (1, "")
    assert err == (
        f"error: --ray {ray_cluster.address}: {line} (`ray get-auth-token` there) in RAY_AUTH_TOKEN or "
        "~/.ray/auth_token\n"
    )


# Slow: the client server starts a Python process per connection, 20-50 s on 2 loaded cores; Ray's own wait for it
# (30 s) is raised on the head above, as it gave up ("Initialization failure from server") on CI's machine. That
# process also died at its start there once in two runs, its own log empty ("SpecificServer startup failed" in the
# client server's): Ray's, not the driver's. The command now connects again itself then (up to three connections);
# the test still runs it up to three times, each failure's logs kept, as a flaky CI run costs more than the overlap.
@pytest.mark.slow
def test_a_ray_client_address_runs_with_the_extra_and_prints_only_the_summary(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:2])
    argv = ["-q", "extract", str(frames_dir), "-o", str(tmp_path / "f.json"), "--ray", ray_cluster.client]
    failures = ""
    for _ in range(3):
        driver = _driver("run_cli", "fakes", argv)
        out, err = driver.communicate(timeout=240)
        if driver.returncode == 0 or "could not start a server for this driver" not in err:
            break
        failures += err + ray_cluster.client_server_logs()
    assert driver.returncode == 0, failures + err + ray_cluster.client_server_logs()
    assert json.loads(out)["frames"] == 2 and out.count("\n") == 1


@pytest.mark.slow  # a driver subprocess whose worker dies and is restarted: ~13 s
def test_stdout_stays_the_summary_when_a_worker_dies(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES[:4])
    argv = ["extract", str(frames_dir), "-o", str(tmp_path / "f.json"), "--ray", ray_cluster.address]
    driver = _driver("run_cli", str(tmp_path / "died"), argv)
    out, err = driver.communicate(timeout=120)
    assert driver.returncode == 0, err
    assert (tmp_path / "died").exists()
    # Before: the raylet's "(raylet) A worker died ..." and "Task Worker.run failed ..." lines came first.
    assert json.loads(out)["frames"] == 4 and out.count("\n") == 1, out


@pytest.mark.slow  # a driver subprocess starting its own Ray: ~20 s
def test_ctrl_c_leaves_stdout_empty_and_says_interrupted(tmp_path, ray_cluster):
    frames_dir = make_frames(tmp_path, shades=SHADES * 3)
    output = tmp_path / "f.json"
    argv = ["extract", str(frames_dir), "-o", str(output), "--ray", "local", "--ray-workers", "2"]
    # Its own process group, which Ctrl-C in a terminal signals whole: the driver and the Ray it started.
    driver = _driver("run_cli", "slow", argv, start_new_session=True)
    _wait_for_blocks(driver, sidecar_path(output), 1)
    os.killpg(driver.pid, signal.SIGINT)
    out, err = driver.communicate(timeout=60)
    # Before: the raylet's "(raylet) Task Worker.run failed ..." lines for the killed blocks came on stdout.
    assert (driver.returncode, out) == (130, ""), err
    assert err.endswith("interrupted\n")


@pytest.mark.slow  # Ray's bounded waits run out: ~10 s
def test_an_address_that_accepts_but_never_answers_is_one_line_after_the_timeout(tmp_path):
    pytest.importorskip("ray")
    with socket.socket() as silent:
        silent.bind(("", 0))  # every interface: Ray replaces 127.0.0.1 with the node's own address
        silent.listen()
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        started = time.monotonic()
        driver = _driver("connect_only", address, 6.0, env=_without_token())
        out, err = driver.communicate(timeout=90)
    assert time.monotonic() - started < 40
    assert (driver.returncode, out) == (0, "")
    # One line, and none of Ray's "Failed to connect to GCS" warnings (one every few seconds, for 20 tries of 40 s).
    assert err.startswith(f"--ray {address}: cannot connect (Failed to connect to Ray cluster at ")
    assert err.endswith("); check the address\n") and err.count("\n") == 1, err


def test_a_client_server_that_cannot_start_the_drivers_server_is_one_line_naming_its_logs():
    def init(**_):
        raise ConnectionAbortedError(
            "Initialization failure from server:\nTraceback (most recent call last):\n"
            "RuntimeError: Proxy failed to Connect to backend!"
        )

    fake_ray = SimpleNamespace(init=init, exceptions=SimpleNamespace(RayError=RuntimeError))
    with pytest.raises(InputError) as raised:
        ray_connect._init(fake_ray, "ray://head:10001", "ray://head:10001")
    assert str(raised.value) == (
        "--ray ray://head:10001: the head's Ray Client server could not start a server for this driver; its "
        "ray_client_server*.err logs say why (a loaded head may need RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S "
        "above 30 there)"
    )


# What a driver is told when the head's client server lost the process it started for it (Ray 2.60's words).
SERVER_DIED = (
    "Initialization failure from server:\nTraceback (most recent call last):\n"
    "RuntimeError: Starting Ray client server failed. See ray_client_server_23000.err for detailed logs."
)


class FlakyRay:
    """A Ray whose `init` fails with `failures` in turn, then connects; a one-CPU cluster."""

    def __init__(self, *failures: Exception):
        self.failures, self.inits = list(failures), 0
        self.exceptions = SimpleNamespace(RayError=RuntimeError)

    def is_initialized(self) -> bool:
        return False

    def init(self, **_):
        self.inits += 1
        if self.failures:
            raise self.failures.pop(0)

    def nodes(self) -> list[dict]:
        return [{"Alive": True, "Resources": {"CPU": 1.0}}]

    def shutdown(self) -> None:
        pass


@pytest.fixture
def listening():
    """A ray:// address where something listens (the TCP check passes; nothing answers)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield f"ray://127.0.0.1:{sock.getsockname()[1]}"


def _connect(fake: FlakyRay, address: str, monkeypatch) -> list[str]:
    """What `extract --ray ADDRESS` tells the user while it connects to `fake`, line by line."""
    monkeypatch.setattr(ray_runner, "import_ray", lambda: fake)
    out = io.StringIO()
    with RayRunner(RayOptions(address=address), Reporter(console=Console(file=out, width=500))):
        pass
    return out.getvalue().splitlines()


def test_a_ray_client_server_that_loses_the_drivers_server_at_its_start_is_connected_to_again(listening, monkeypatch):
    fake = FlakyRay(ConnectionAbortedError(SERVER_DIED), ConnectionAbortedError(SERVER_DIED))
    notices = _connect(fake, listening, monkeypatch)
    assert fake.inits == 3
    assert notices == [
        f"--ray {listening}: the head's Ray Client server lost the process it started for this driver; connecting "
        f"again ({attempt} of 3)"
        for attempt in (2, 3)
    ]


def test_a_ray_client_server_that_loses_it_three_times_is_the_one_line(listening, monkeypatch):
    fake = FlakyRay(*(ConnectionAbortedError(SERVER_DIED) for _ in range(3)))
    with pytest.raises(InputError) as raised:
        _connect(fake, listening, monkeypatch)
    assert fake.inits == 3
    assert str(raised.value) == (
        f"--ray {listening}: the head's Ray Client server could not start a server for this driver; its "
        "ray_client_server*.err logs say why (a loaded head may need RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S "
        "above 30 there)"
    )


@pytest.mark.parametrize(
    "failure, line",
    [
        (
            ConnectionAbortedError("Initialization failure from server:\nRuntimeError: Proxy failed to Connect"),
            "the head's Ray Client server could not start a server for this driver; its ray_client_server*.err logs "
            "say why (a loaded head may need RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S above 30 there)",
        ),
        (
            ConnectionError("ray client connection timeout"),
            "cannot connect (ray client connection timeout); check the address",
        ),
        (
            RuntimeError("Version mismatch: The cluster was started with: Ray: 2.59.0 ..."),
            "cannot connect (Version mismatch: The cluster was started with: Ray: 2.59.0 ...); check the address",
        ),
    ],
    ids=["no-channel", "no-answer", "version"],
)
def test_other_ray_client_failures_are_not_tried_again(listening, monkeypatch, failure, line):
    fake = FlakyRay(failure)
    with pytest.raises(InputError) as raised:
        _connect(fake, listening, monkeypatch)
    assert (fake.inits, str(raised.value)) == (1, f"--ray {listening}: {line}")


def connect_only(address: str, timeout: float) -> None:
    """Entry point of a subprocess: reach `address` as `extract --ray` does, and print the error line."""
    from handover_cli.stages.extract.ray_runner import RayRunner

    try:
        with RayRunner(RayOptions(address=address, connect_timeout=timeout)):
            pass
    except InputError as err:
        print(err, file=sys.stderr)


# --- a pool the cluster cannot hold, and addresses where nothing answers (no cluster started) -------------------------


def test_the_pool_is_fitted_to_the_nodes_so_every_worker_is_placed():
    # 3 workers on one 2-CPU node: 2 // 3 -> 1 CPU each would leave the third unplaced, and extract waiting on it.
    assert fit_workers([2.0], [None], 3) == 0.6666
    assert fit_workers([2.0], [None], 1) == 2.0
    # 1 + 3 CPUs, 2 workers: 2 each would fit the second node only once; 1.5 puts both there.
    assert fit_workers([1.0, 3.0], [None, None], 2) == 1.5
    # GPU workers: two nodes of one GPU hold two, never three; a node's CPUs are shared among its GPU workers.
    assert fit_workers([8.0, 8.0], [1, 1], 2) == 8.0
    assert fit_workers([8.0, 8.0], [1, 1], 3) is None
    assert fit_workers([8.0], [2], 2) == 4.0
    assert fit_workers([0.0], [None], 1) is None


@pytest.mark.parametrize(
    "nodes, gpus, count, line",
    [
        (
            [{"CPU": 8.0, "GPU": 1.0}, {"CPU": 8.0, "GPU": 1.0}],
            1.0,
            3,
            "--ray-workers 3: the cluster has room for 2 workers of 1 GPU each; pass --ray-workers 2, or a smaller "
            "--ray-gpus-per-worker",
        ),
        (
            [{"CPU": 8.0, "GPU": 1.0}, {"CPU": 8.0, "GPU": 1.0}],
            2.0,
            1,
            "--ray-gpus-per-worker 2: no node has that many GPUs (the most on one node: 1); pass a smaller value, "
            "or 0 for CPU workers",
        ),
        ([{"CPU": 0.0}], 0.0, 1, "--ray-workers 1: the cluster's 0 CPUs cannot hold 1 worker"),
    ],
    ids=["gpu-room", "gpus-per-node", "no-cpus"],
)
def test_a_pool_the_nodes_cannot_hold_is_refused_in_one_line(nodes, gpus, count, line):
    # Two 1-GPU nodes hold 2 GPUs in all, yet no actor of 2 GPUs can be placed: the check is per node.
    with pytest.raises(InputError) as err:
        fit_pool(nodes, gpus, count)
    assert str(err.value) == line


@pytest.mark.parametrize("flag, value", [("--ray-workers", "3"), ("--ray-gpus-per-worker", "1")])
def test_a_ray_option_without_ray_is_refused(cli, tmp_path, flag, value):
    frames_dir = make_frames(tmp_path, shades=(10,))
    result = cli("extract", frames_dir, "-o", tmp_path / "f.json", flag, value)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {flag}: only with --ray; add --ray local (or auto, or the cluster's address)\n",
    )
    assert not (tmp_path / "f.json").exists()


def test_an_address_where_nothing_listens_is_one_line_at_once(tmp_path, closed_port):
    pytest.importorskip("ray")
    frames_dir = make_frames(tmp_path, shades=(10,))
    address = f"127.0.0.1:{closed_port}"
    command = [sys.executable, "-m", "handover_cli", "extract", str(frames_dir), "-o", str(tmp_path / "f.json")]
    started = time.monotonic()
    # A subprocess, timed: left to itself, Ray retries 20 times for 40 s each, a GCS warning every few seconds.
    done = subprocess.run([*command, "--ray", address], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert time.monotonic() - started < 30
    assert (done.returncode, done.stdout) == (1, "")
    assert done.stderr == (
        f"error: --ray {address}: nothing answers at {address} (Connection refused); start the cluster "
        "(`ray start --head`) or check the address\n"
    )


def test_the_ray_extra_brings_ray_client_for_ray_addresses():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["ray"] == ["ray[client]==2.60.0"]  # plain `ray` lacks grpcio: ray:// said "requires ray[client]"
    pytest.importorskip("ray")
    pytest.importorskip("grpc", reason="Ray is installed without its [client] extra")
