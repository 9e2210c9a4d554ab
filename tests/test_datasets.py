"""`handover datasets`: the registry, and `fetch` against a file server on 127.0.0.1 serving a small payload
pinned in place of kwan2020 (the real file is never served nor downloaded here)."""

from __future__ import annotations

import hashlib
import json
import re
import socket
import threading
import time
from pathlib import Path

import pytest
from helpers import Cli
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from handover_cli import datasets
from handover_cli.errors import HandoverError, InputError

SHARED_DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
PAYLOAD = b'[{"video_name": "video_1_ml.json", "frame": 0}]\n'
WRONG = PAYLOAD.replace(b"0}", b"1}")


def test_fetch_writes_the_verified_file_then_finds_it_present_without_a_request(file_server, pin_kwan2020, tmp_path):
    pin_kwan2020(PAYLOAD, file_server.serve("/post_processing.json", PAYLOAD))
    root = tmp_path / "datasets"

    first = datasets.fetch("kwan2020", root)
    second = datasets.fetch("kwan2020", root)

    path = root / "kwan2020" / "post_processing.json"
    assert (first.status, first.path) == ("fetched", path)
    assert (second.status, second.path) == ("present", path)
    assert path.read_bytes() == PAYLOAD
    assert [p.name for p in path.parent.iterdir()] == ["post_processing.json"]  # no temp file left
    assert file_server.requests == ["/post_processing.json"]


def test_cli_fetch_prints_the_path_and_says_when_already_present(cli, file_server, pin_kwan2020, tmp_path, monkeypatch):
    pin_kwan2020(PAYLOAD, file_server.serve("/post_processing.json", PAYLOAD))
    monkeypatch.chdir(tmp_path)

    first = cli("datasets", "fetch", "kwan2020")
    second = cli("datasets", "fetch", "kwan2020")

    assert (first.exit_code, first.stdout) == (0, "datasets/kwan2020/post_processing.json\n")
    assert (tmp_path / "datasets" / "kwan2020" / "post_processing.json").read_bytes() == PAYLOAD
    assert (second.exit_code, second.stdout) == (0, "datasets/kwan2020/post_processing.json\n")
    assert second.stderr == (
        "kwan2020: already present at datasets/kwan2020/post_processing.json (sha256 verified); nothing downloaded\n"
    )
    assert file_server.requests == ["/post_processing.json"]


def test_url_option_fetches_from_a_mirror_under_the_pinned_hash(cli, file_server, pin_kwan2020, tmp_path):
    pin_kwan2020(PAYLOAD)  # the pinned URL points at a closed port: only the mirror can answer
    mirror = file_server.serve("/mirror/post_processing.json", PAYLOAD)

    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--url", mirror)

    assert result.exit_code == 0
    assert (tmp_path / "kwan2020" / "post_processing.json").read_bytes() == PAYLOAD


@pytest.mark.parametrize(
    "body, found",
    [
        (WRONG, f"{len(WRONG)} bytes, sha256 {hashlib.sha256(WRONG).hexdigest()}"),
        (PAYLOAD[:-1], f"{len(PAYLOAD) - 1} bytes, sha256 {hashlib.sha256(PAYLOAD[:-1]).hexdigest()}"),
        (PAYLOAD + b" " * 100_000, f"more than {len(PAYLOAD)} bytes"),
    ],
    ids=["other-hash", "short", "too-long"],
)
def test_a_download_that_is_not_the_pinned_file_is_refused_and_nothing_is_kept(
    cli, file_server, pin_kwan2020, tmp_path, body, found
):
    url = file_server.serve("/post_processing.json", body)
    entry = pin_kwan2020(PAYLOAD, url)
    path = tmp_path / "kwan2020" / "post_processing.json"

    result = cli("-q", "datasets", "fetch", "kwan2020", "--root", tmp_path)

    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {url}: not the pinned kwan2020 file ({found}; expected {len(PAYLOAD)} bytes, sha256 "
        f"{entry.sha256}); nothing was kept: check --url, or copy the right file to {path}\n"
    )
    assert list(path.parent.iterdir()) == []


def test_an_unreachable_host_names_the_url_and_where_to_copy_the_file(cli, pin_kwan2020, tmp_path, closed_port):
    url = f"http://127.0.0.1:{closed_port}/post_processing.json"
    pin_kwan2020(PAYLOAD, url)
    path = tmp_path / "kwan2020" / "post_processing.json"

    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path)

    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr == (
        f"error: cannot download kwan2020 from {url} (Connection refused); check the network, "
        f"or download it elsewhere and copy it to {path}\n"
    )
    assert not path.parent.exists()


def test_an_http_error_names_its_status(file_server, pin_kwan2020, tmp_path):
    url = file_server.url("/gone.json")
    pin_kwan2020(PAYLOAD, url)
    path = tmp_path / "kwan2020" / "post_processing.json"

    with pytest.raises(HandoverError) as raised:
        datasets.fetch("kwan2020", tmp_path)

    assert str(raised.value) == (
        f"cannot download kwan2020 from {url} (HTTP 404 Not Found); check the network, "
        f"or download it elsewhere and copy it to {path}"
    )


def test_a_connection_lost_mid_download_keeps_nothing(file_server, pin_kwan2020, tmp_path):
    url = file_server.serve("/post_processing.json", PAYLOAD[:10], length=len(PAYLOAD))
    pin_kwan2020(PAYLOAD, url)

    with pytest.raises(HandoverError) as raised:
        datasets.fetch("kwan2020", tmp_path)

    assert str(raised.value) == (
        f"cannot download kwan2020 from {url} (connection closed after 10 bytes); check the network, "
        f"or download it elsewhere and copy it to {tmp_path / 'kwan2020' / 'post_processing.json'}"
    )

    assert list((tmp_path / "kwan2020").iterdir()) == []


def test_a_url_urllib_cannot_open_names_the_option(cli, pin_kwan2020, tmp_path):
    pin_kwan2020(PAYLOAD)

    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--url", "mirror/post_processing.json")

    assert (result.exit_code, result.stderr) == (
        1,
        "error: --url mirror/post_processing.json: not a URL urllib can open "
        "(unknown url type: 'mirror/post_processing.json')\n",
    )


def test_a_present_file_with_another_hash_is_refused_and_left_as_it_is(cli, file_server, pin_kwan2020, tmp_path):
    entry = pin_kwan2020(PAYLOAD, file_server.serve("/post_processing.json", PAYLOAD))
    path = tmp_path / "kwan2020" / "post_processing.json"
    path.parent.mkdir()
    path.write_bytes(WRONG)

    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path)

    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {path}: present but not the pinned kwan2020 file ({len(WRONG)} bytes, sha256 "
        f"{hashlib.sha256(WRONG).hexdigest()}; expected {len(PAYLOAD)} bytes, sha256 {entry.sha256}); "
        "left as it is: move or delete it, then run `handover datasets fetch kwan2020` again\n"
    )
    assert path.read_bytes() == WRONG
    assert file_server.requests == []


def test_an_unknown_dataset_names_the_known_ones(cli):
    result = cli("datasets", "fetch", "nope")

    assert (result.exit_code, result.stderr) == (1, "error: unknown dataset 'nope'; known datasets: kwan2020\n")


def test_list_reports_missing_present_and_mismatch(cli, pin_kwan2020, tmp_path):
    entry = pin_kwan2020(PAYLOAD)
    path = tmp_path / "kwan2020" / "post_processing.json"

    def row(status: str) -> str:
        fields = (entry.name, entry.file_name, entry.size, entry.sha256, status, path, entry.url, entry.description)
        return "\t".join(map(str, fields))

    header = "name\tfile\tsize_bytes\tsha256\tstatus\tpath\turl\tdescription"
    missing = cli("-q", "datasets", "list", "--root", tmp_path)
    path.parent.mkdir()
    path.write_bytes(WRONG)
    mismatch = cli("-q", "datasets", "list", "--root", tmp_path)
    path.write_bytes(PAYLOAD)
    present = cli("-q", "datasets", "list", "--root", tmp_path, "--json")

    assert missing.stdout == f"{header}\n{row('missing')}\n"
    assert mismatch.stdout == f"{header}\n{row('mismatch')}\n"
    assert json.loads(present.stdout) == [
        {
            "name": "kwan2020",
            "file": "post_processing.json",
            "size_bytes": len(PAYLOAD),
            "sha256": entry.sha256,
            "status": "present",
            "path": str(path),
            "url": entry.url,
            "description": entry.description,
        }
    ]


def test_the_registry_describes_kwan2020_as_downloaded_never_redistributed():
    entry = datasets.DATASETS["kwan2020"]
    assert "25 videos, 2,358 frames, authors' release, no licence stated: downloaded, never redistributed" in (
        entry.description
    )
    assert entry.path() == Path("datasets/kwan2020/post_processing.json")


def test_find_dataset_returns_the_first_verified_copy(pin_kwan2020, tmp_path):
    pin_kwan2020(PAYLOAD)
    wrong, good, missing = tmp_path / "wrong", tmp_path / "good", tmp_path / "missing"
    for root, body in ((wrong, WRONG), (good, PAYLOAD)):
        (root / "kwan2020").mkdir(parents=True)
        (root / "kwan2020" / "post_processing.json").write_bytes(body)

    assert datasets.find_dataset("kwan2020", (missing, wrong, good)) == good / "kwan2020" / "post_processing.json"
    assert datasets.find_dataset("kwan2020", (missing, wrong)) is None
    with pytest.raises(InputError, match="^unknown dataset 'x'"):
        datasets.find_dataset("x")


def test_the_pinned_size_and_hash_match_the_shared_copy():
    shared = SHARED_DATASETS / "kwan2020" / "post_processing.json"
    if not shared.is_file():
        pytest.skip(f"{shared} is not present (shared datasets missing)")
    assert datasets.find_dataset("kwan2020", (SHARED_DATASETS,)) == shared


# --- --deadline bounds the whole fetch: a server that answers slowly at any step is cut off at it ---------------

DEADLINE_S = 0.5
SLACK_S = 1.5  # the cut is at the deadline; the slack is for a loaded machine


def _trickle_headers(handler) -> None:
    """The status line and headers a byte every 0.05 s (about 3 s in all, then it stops by itself)."""
    head = f"HTTP/1.0 200 OK\r\nContent-Length: {len(PAYLOAD)}\r\nX-Pad: {'.' * 20}\r\n\r\n".encode()
    try:
        for byte in head:
            handler.wfile.write(bytes([byte]))
            handler.wfile.flush()
            time.sleep(0.05)
    except (BrokenPipeError, ConnectionResetError):
        pass  # cut off, as it should be


def _slow_hop(handler) -> None:
    """/hop/N waits 0.3 s, then redirects to /hop/N+1, nine times (about 3 s in all), then serves PAYLOAD."""
    hop = int(handler.path.rsplit("/", 1)[1])
    time.sleep(0.3)
    try:
        handler.send_response(302 if hop < 9 else 200)
        if hop < 9:
            handler.send_header("Location", f"/hop/{hop + 1}")
        handler.send_header("Content-Length", "0" if hop < 9 else str(len(PAYLOAD)))
        handler.end_headers()
        if hop == 9:
            handler.wfile.write(PAYLOAD)
    except (BrokenPipeError, ConnectionResetError):
        pass


@pytest.mark.parametrize("answer", [_trickle_headers, _slow_hop], ids=["trickled-headers", "slow-redirects"])
def test_the_deadline_cuts_off_headers_and_redirects_too(cli, pin_kwan2020, tmp_path, file_server, answer):
    for hop in range(10):
        file_server.answer(f"/hop/{hop}", answer)
    url = file_server.url("/hop/0")
    pin_kwan2020(PAYLOAD, url)
    path = tmp_path / "kwan2020" / "post_processing.json"

    started = time.monotonic()
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--deadline", str(DEADLINE_S))

    assert time.monotonic() - started < DEADLINE_S + SLACK_S
    assert (result.exit_code, result.stderr.splitlines()[-1]) == (
        1,
        f"error: cannot download kwan2020 from {url} (no answer within the 0.5 s --deadline); check the network, "
        f"or download it elsewhere and copy it to {path}",
    )
    assert not path.exists()


def test_a_deadline_above_the_bound_is_echoed_as_typed(cli, pin_kwan2020, tmp_path):
    pin_kwan2020(PAYLOAD)
    result = cli("datasets", "fetch", "kwan2020", "--root", tmp_path, "--deadline", "1000001")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: --deadline 1000001: must be more than 0 and at most 1000000 seconds\n",
    )


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(st.floats(max_value=0), st.floats(min_value=1e6, exclude_min=True)),
    st.sampled_from(["{!r}", "{:e}", "{:.3f}", "{:g}"]),
)
def test_any_out_of_bounds_deadline_is_echoed_as_typed(seconds, spelling):
    typed = spelling.format(seconds)
    assume(not 0 < float(typed) <= 10**6)  # `{:g}` rounds 1000000.5 into the bounds
    result = Cli()("datasets", "fetch", "kwan2020", "--deadline", typed)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: --deadline {typed}: must be more than 0 and at most 1000000 seconds\n",
    )


@pytest.fixture
def tls_trickle():
    """A port that takes a TLS ClientHello, then sends a record header and its body a byte every 0.1 s (about
    3 s in all): each byte comes well within a read timeout, the handshake never ends."""
    server = socket.create_server(("127.0.0.1", 0))

    def answer():
        conn, _ = server.accept()
        with conn:
            conn.recv(4096)
            try:
                conn.sendall(b"\x16\x03\x03\x40\x00")
                for _ in range(30):
                    conn.sendall(b"\x00")
                    time.sleep(0.1)
            except OSError:
                pass  # cut off, as it should be

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    yield server.getsockname()[1]
    server.close()


def test_the_deadline_cuts_off_a_tls_handshake(pin_kwan2020, tmp_path, tls_trickle):
    pin_kwan2020(PAYLOAD)
    url = f"https://127.0.0.1:{tls_trickle}/post_processing.json"

    started = time.monotonic()
    with pytest.raises(HandoverError) as raised:
        datasets.fetch("kwan2020", tmp_path, url=url, deadline=DEADLINE_S)

    assert time.monotonic() - started < DEADLINE_S + SLACK_S
    assert str(raised.value) == (
        f"cannot download kwan2020 from {url} (no answer within the 0.5 s --deadline); check the network, "
        f"or download it elsewhere and copy it to {tmp_path / 'kwan2020' / 'post_processing.json'}"
    )


# --- an empty URL, a trickling server, a progress bar, deadlines out of bounds, a redirect loop -----------------------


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
