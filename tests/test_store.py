"""Atomic writes that leave the old file whole when they fail, validated loads, and the sidecar's torn tail."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ENOSPC_LINE, enospc

from handover_cli.errors import InputError, OutputError, SchemaError
from handover_cli.io import store
from handover_cli.io.store import (
    Sidecar,
    atomic_open,
    atomic_write_bytes,
    atomic_write_json,
    ensure_dir,
    load_artifact,
    read_json,
    remove_stale_temps,
)
from handover_cli.schemas import (
    InputFile,
)

ROOT = Path(__file__).resolve().parents[1]


def leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


@pytest.mark.parametrize("step", ["fsync", "replace"])
def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch, step):
    target = tmp_path / "feats.json"
    target.write_bytes(b"old, whole")

    def fail(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store.os, step, fail)
    with pytest.raises(OutputError) as caught:
        atomic_write_bytes(target, b"new" * 1000)
    assert str(caught.value) == (
        f"{target}: cannot write (No space left on device); free some space or choose another location"
    )
    assert target.read_bytes() == b"old, whole"
    assert leftovers(tmp_path) == []


def test_interrupted_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "frames.json"
    atomic_write_json(target, {"videos": 1})

    def interrupt(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(store.os, "replace", interrupt)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_json(target, {"videos": 2})
    assert json.loads(target.read_text()) == {"videos": 1}
    assert leftovers(tmp_path) == []


def test_write_replaces_whole_and_uses_the_usual_permissions(tmp_path):
    target = tmp_path / "sub" / "out.bin"
    atomic_write_bytes(target, b"first")
    atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert target.stat().st_mode & 0o777 == store.FILE_MODE
    assert leftovers(target.parent) == []


def test_write_onto_a_folder_or_under_a_file(tmp_path):
    with pytest.raises(OutputError) as caught:
        atomic_write_bytes(tmp_path, b"x")
    assert str(caught.value) == f"{tmp_path}: is a folder; give a file path"
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError) as caught:
        atomic_write_bytes(tmp_path / "file" / "out.json", b"x")
    assert str(caught.value) == f"{tmp_path / 'file'}: exists and is a file, not a folder; choose another output path"


def test_ensure_dir_on_an_unwritable_folder(tmp_path, monkeypatch):
    # root ignores permission bits, so stand in for a read-only folder through os.access.
    monkeypatch.setattr(store.os, "access", lambda path, mode: False)
    with pytest.raises(OutputError) as caught:
        ensure_dir(tmp_path)
    assert str(caught.value) == f"{tmp_path}: folder is not writable; choose a writable location"


@pytest.mark.parametrize(
    "content,message",
    [
        (None, "{path}: no such thing"),
        ("{", "{path}: not valid JSON (line 1, column 2: Expecting property name enclosed in double quotes)"),
        ("[1,\n 2,]", "{path}: not valid JSON (line 2, column 4: Expecting value)"),
    ],
)
def test_read_json_errors(tmp_path, content, message):
    path = tmp_path / "x.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(InputError) as caught:
        read_json(path, "thing")
    assert str(caught.value) == message.format(path=path)


def test_read_json_of_a_binary_file_says_it_is_not_that_file_and_what_to_do(tmp_path, cli):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42\xb3")
    with pytest.raises(InputError) as caught:
        read_json(video, "thing", "make one")
    assert str(caught.value) == f"{video}: not a thing: not UTF-8 text (byte 0xb3 at offset 12); make one"
    result = cli("merge", video, "-o", tmp_path / "all.json")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {video}: not a feature store: not UTF-8 text (byte 0xb3 at offset 12); "
        "write one with `handover extract FRAMES -o FILE`\n",
    )


def test_read_json_on_a_folder(tmp_path):
    with pytest.raises(InputError) as caught:
        read_json(tmp_path, "feature store")
    assert str(caught.value) == f"{tmp_path}: is a folder, expected a feature store (JSON)"


def test_read_json_says_what_to_do_when_the_file_is_missing_or_a_folder(tmp_path):
    for path, message in [
        (tmp_path / "x.json", f"{tmp_path / 'x.json'}: no such thing; make one"),
        (tmp_path, f"{tmp_path}: is a folder, expected a thing (JSON); make one"),
    ]:
        with pytest.raises(InputError) as caught:
            read_json(path, "thing", "make one")
        assert str(caught.value) == message


def test_load_artifact_names_the_field(tmp_path):
    path = tmp_path / "input.json"
    path.write_text(json.dumps({"path": "a", "sha256": 3}))
    with pytest.raises(SchemaError) as caught:
        load_artifact(path, InputFile)
    assert str(caught.value) == f"{path}: field 'sha256': Input should be a valid string"


def test_sidecar_appends_and_reads_back(tmp_path):
    sidecar = Sidecar(tmp_path / "feats.json.partial")
    assert list(sidecar.read()) == []
    sidecar.append([{"key": "a/0"}, {"key": "a/10"}])
    sidecar.append([])
    sidecar.append([{"key": "a/20"}])
    assert [row["key"] for row in sidecar.read()] == ["a/0", "a/10", "a/20"]
    sidecar.remove()
    assert not sidecar.path.exists()
    sidecar.remove()


def test_sidecar_ignores_a_torn_tail_and_repairs_it_on_append(tmp_path):
    sidecar = Sidecar(tmp_path / "feats.json.partial")
    sidecar.append([{"key": "a/0"}, {"key": "a/10"}])
    with open(sidecar.path, "a") as handle:
        handle.write('{"key": "a/2')  # a kill in the middle of a line
    assert [row["key"] for row in sidecar.read()] == ["a/0", "a/10"]
    sidecar.append([{"key": "a/20"}])
    assert [row["key"] for row in sidecar.read()] == ["a/0", "a/10", "a/20"]
    assert sidecar.path.read_text().count("\n") == 3


def test_sidecar_stops_at_a_line_that_is_not_json(tmp_path):
    sidecar = Sidecar(tmp_path / "feats.json.partial")
    sidecar.path.write_text('{"key": "a/0"}\n{"key": \n{"key": "a/20"}\n')
    assert [row["key"] for row in sidecar.read()] == ["a/0"]


def test_sidecar_rows_are_fsynced(tmp_path, monkeypatch):
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(store.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    Sidecar(tmp_path / "s.partial").append([{"key": "a/0"}])
    assert len(synced) == 1


# --- temporaries of killed writes, and full disks ---------------------------------------------------------------------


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


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_json_artifacts_never_hold_non_finite_numbers(tmp_path, value):
    path = tmp_path / "metrics.json"
    with pytest.raises(OutputError) as caught:
        atomic_write_json(path, {"f1": value})
    assert str(caught.value) == (
        f"{path}: not written: a value is NaN or infinite, which JSON cannot hold; please report this bug"
    )
    assert list(tmp_path.iterdir()) == []
