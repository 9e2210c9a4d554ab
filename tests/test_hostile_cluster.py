"""Hostile use of the scale-out and download paths: a Ray pool larger than the cluster, addresses where nothing
answers, options that do nothing, shards of other versions or other float noise, and downloads that are empty,
trickle or loop. Each case is one line on stderr, or works; none hangs.

The cases that need a running Ray cluster (token authentication, Ray's own lines on stdout, a pool on 2 CPUs)
are in test_extract_ray.py, beside the one cluster that module starts.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from fake_perception import CONFIG, fake_modules, make_frames

from handover_cli import __version__
from handover_cli.errors import InputError
from handover_cli.stages.extract import extract
from handover_cli.stages.extract.merge import TOLERANCE
from handover_cli.stages.extract.ray_runner import fit_pool, fit_workers

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD = b'[{"video_name": "video_1_ml.json", "frame": 0}]\n'


@pytest.fixture
def closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# --- the Ray pool ------------------------------------------------------------------------------------------------


def test_the_pool_is_fitted_to_the_nodes_so_every_worker_is_placed():
    # 3 workers on one 2-CPU node asked for 2 // 3 -> 1 CPU each: the third never started, and extract hung.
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
    # Two 1-GPU nodes: 2 GPUs in all passed the old check, yet no actor of 2 GPUs could ever be placed.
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
    # A subprocess: before, Ray retried 20 times for 40 s each, a GCS warning every few seconds.
    done = subprocess.run([*command, "--ray", address], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert time.monotonic() - started < 30
    assert (done.returncode, done.stdout) == (1, "")
    assert done.stderr == (
        f"error: --ray {address}: nothing answers at {address} (Connection refused); start the cluster "
        "(`ray start --head`) or check the address\n"
    )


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


def test_the_ray_extra_brings_ray_client_for_ray_addresses():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["ray"] == ["ray[client]==2.60.0"]  # plain `ray` lacks grpcio: ray:// said "requires ray[client]"
    pytest.importorskip("ray")
    pytest.importorskip("grpc", reason="Ray is installed without its [client] extra")


# --- merge -------------------------------------------------------------------------------------------------------


def _shard_and_whole(tmp_path: Path) -> tuple[Path, Path, dict]:
    frames_dir = make_frames(tmp_path, shades=(10, 20, 30, 40))
    whole, shard = tmp_path / "whole.json", tmp_path / "shard.json"
    extract([frames_dir], whole, CONFIG, modules=fake_modules())
    extract([frames_dir], shard, CONFIG.model_copy(update={"shard": "1/3"}), modules=fake_modules())  # clip/0, /3
    return whole, shard, json.loads(shard.read_text())


def test_merge_refuses_a_shard_of_another_toolkit_version(tmp_path, cli):
    whole, shard, data = _shard_and_whole(tmp_path)
    data["meta"]["toolkit_version"] = "0.0.9"
    shard.write_text(json.dumps(data))
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {shard}: made with another toolkit version (handover 0.0.9 vs {__version__}) than {whole}; "
        "merge only the parts of one run\n",
    )


def test_merge_takes_a_frame_two_runs_hold_with_float_noise_as_one(tmp_path, cli):
    # Head-pose yaw differed by about 2e-5 between a shard and the whole run (another batch make-up), and merge
    # refused it with "relabel one of them".
    whole, shard, data = _shard_and_whole(tmp_path)
    data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"] += 2e-5
    data["frames"][0]["keypoint_detection"]["pred_keypoints"][0][0][0] += 4e-4
    shard.write_text(json.dumps(data))
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["duplicates"] == len(data["frames"])
    merged = json.loads((tmp_path / "all.json").read_text())["frames"]
    assert merged == json.loads(whole.read_text())["frames"]  # the first store's record is kept


def test_merge_refuses_a_frame_beyond_float_noise_and_says_why(tmp_path, cli):
    whole, shard, data = _shard_and_whole(tmp_path)
    yaw = data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"]
    data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"] = yaw + 1.5
    shard.write_text(json.dumps(data))
    key = f"{data['frames'][0]['video_name']}/{data['frames'][0]['frame']}"
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: frame {key}: {whole} and {shard} disagree on its head_pose_estimation.predictions[1].yaw "
        f"({yaw!r} vs {yaw + 1.5!r}), beyond float noise (±{TOLERANCE['abs_tol']:g} or "
        f"{TOLERANCE['rel_tol']:g} relative); they hold other detections of it: merge stores whose frames do not "
        "overlap, e.g. the --shard K/N parts of one run\n",
    )


# --- datasets fetch ----------------------------------------------------------------------------------------------


def test_an_empty_url_is_refused_not_replaced_by_the_pinned_one(cli, pin_kwan2020, tmp_path, file_server):
    pin_kwan2020(PAYLOAD, file_server.serve("/post_processing.json", PAYLOAD))
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--url", "")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: --url '': empty; give a mirror's URL, or leave --url out for the pinned one\n",
    )
    assert file_server.requests == []


def _drip(handler) -> None:
    """A byte every 0.05 s: never slow enough for a read timeout, never done in a test's time."""
    handler.send_response(200)
    handler.send_header("Content-Length", str(len(PAYLOAD)))
    handler.end_headers()
    try:
        for byte in PAYLOAD:
            handler.wfile.write(bytes([byte]))
            handler.wfile.flush()
            time.sleep(0.05)
    except (BrokenPipeError, ConnectionResetError):
        pass  # the download gave up, as it should


def test_a_trickling_server_is_cut_off_at_the_deadline_and_nothing_is_kept(cli, pin_kwan2020, tmp_path, file_server):
    url = file_server.answer("/post_processing.json", _drip)
    pin_kwan2020(PAYLOAD, url)
    path = tmp_path / "kwan2020" / "post_processing.json"
    started = time.monotonic()
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--deadline", "0.5")
    assert time.monotonic() - started < 2
    assert result.exit_code == 1
    last = result.stderr.splitlines()[-1]
    assert re.fullmatch(
        rf"error: cannot download kwan2020 from {re.escape(url)} \([0-9]+ of {len(PAYLOAD)} bytes after the 0\.5 s "
        rf"--deadline\); check the network, or download it elsewhere and copy it to {re.escape(str(path))}",
        last,
    ), last
    assert list(path.parent.iterdir()) == []


def test_a_download_shows_a_progress_bar_on_stderr(cli, pin_kwan2020, tmp_path, file_server):
    pin_kwan2020(PAYLOAD, file_server.serve("/post_processing.json", PAYLOAD))
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path)
    assert result.exit_code == 0, result.stderr
    bars = [line for line in result.stderr.splitlines() if line.startswith("kwan2020 ━")]
    assert bars and f"{len(PAYLOAD)}/{len(PAYLOAD)}" in bars[-1], result.stderr


@pytest.mark.parametrize("deadline", ["0", "-1", "1e308", "nan"])
def test_a_deadline_out_of_bounds_is_one_line(cli, pin_kwan2020, tmp_path, deadline):
    pin_kwan2020(PAYLOAD)
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--deadline", deadline)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: --deadline {deadline}: must be more than 0 and at most 1000000 seconds\n",
    )


def _loop(handler) -> None:
    handler.send_response(302)
    handler.send_header("Location", handler.path)
    handler.send_header("Content-Length", "0")
    handler.end_headers()


def test_a_redirect_loop_is_one_line(cli, pin_kwan2020, tmp_path, file_server):
    url = file_server.answer("/loop", _loop)
    pin_kwan2020(PAYLOAD, url)
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: cannot download kwan2020 from {url} (HTTP 302 The HTTP server returned a redirect error that "
        "would lead to an infinite loop.); check the network, or download it elsewhere and copy it to "
        f"{tmp_path / 'kwan2020' / 'post_processing.json'}\n",
    )
