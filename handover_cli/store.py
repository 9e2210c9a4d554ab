"""Atomic writes, validated loads, hashes, and the append-only sidecar that makes long stages resumable."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TypeVar

from pydantic import BaseModel, ValidationError

from handover_cli.errors import InputError, OutputError, SchemaError

M = TypeVar("M", bound=BaseModel)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; finished artifacts get the usual permissions (0666 less the umask).
FILE_MODE = 0o666 & ~_umask()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def ensure_dir(path: Path) -> Path:
    """Create `path` as a folder or explain in one line why it cannot be."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: exists and is a file, not a folder; choose another output path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{path}: cannot create folder ({err.strerror}); choose a writable location") from err
    if not os.access(path, os.W_OK):
        raise OutputError(f"{path}: folder is not writable; choose a writable location")
    return path


@contextmanager
def atomic_open(path: Path, mode: str = "wb") -> Iterator[IO]:
    """A handle on a temp file in `path`'s folder; on a clean exit it is fsynced and renamed over `path`
    (then the folder is fsynced), on any error removed: readers see the old file or the new one, never half."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give a file path")
    ensure_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise OutputError(f"{path}: cannot write ({err.strerror}); choose a writable location") from err
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            os.fchmod(handle.fileno(), FILE_MODE)
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def lock_path(path: Path) -> Path:
    """`FEATS.lock` beside the store `FEATS` (e.g. `feats.json.lock`); it is never removed, so that every process
    locks the same file."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


@contextmanager
def store_lock(path: Path) -> Iterator[None]:
    """Hold the exclusive OS lock of the store `path` (an flock on `lock_path(path)`) for the block: every
    writer of a store and of the files beside it that belong to it takes it, then re-reads what it changes."""
    lock = lock_path(path)
    ensure_dir(lock.parent)
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, FILE_MODE)
    except OSError as err:
        raise OutputError(f"{lock}: cannot create the lock file ({err.strerror}); choose a writable location") from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def dump_json(data: BaseModel | dict | list) -> str:
    if isinstance(data, BaseModel):
        return data.model_dump_json(indent=1) + "\n"
    return json.dumps(data, indent=1) + "\n"


def atomic_write_json(path: Path, data: BaseModel | dict | list) -> None:
    atomic_write_text(path, dump_json(data))


def read_json(path: Path, what: str = "file"):
    """Parse JSON or raise one line naming the file and the position of the problem."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such {what}")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {what} (JSON)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read {what} ({err})") from err
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from err


def validation_message(path: Path, err: ValidationError) -> str:
    """The first problem, as `file: field.path: message (+N more)`."""
    first = err.errors()[0]
    where = ".".join(str(part) for part in first["loc"]) or "<top level>"
    more = f" (+{err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{path}: field '{where}': {first['msg']}{more}"


def validate(path: Path, model: type[M], data) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise SchemaError(validation_message(path, err)) from err


def load_artifact(path: Path, model: type[M], what: str = "file") -> M:
    return validate(Path(path), model, read_json(path, what))


class Sidecar:
    """Append-only JSON-lines file: each line is written and fsynced whole, so a kill loses at most
    the line in flight; a torn last line is ignored on read."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def read(self) -> Iterator[dict]:
        if not self.path.exists():
            return
        with open(self.path, encoding="utf-8") as handle:
            for line in handle:
                if not line.endswith("\n"):
                    break
                try:
                    yield json.loads(line)
                except json.JSONDecodeError:
                    break

    def append(self, rows: list[dict]) -> None:
        if not rows:
            return
        self._truncate_torn_tail()
        payload = "".join(json.dumps(row) + "\n" for row in rows)
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())

    def _truncate_torn_tail(self) -> None:
        if not self.path.exists():
            return
        with open(self.path, "rb+") as handle:
            data = handle.read()
            if data and not data.endswith(b"\n"):
                handle.truncate(data.rfind(b"\n") + 1)

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
