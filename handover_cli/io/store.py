"""Atomic writes, validated loads, hashes, and the append-only sidecar that makes long stages resumable."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import tempfile
import time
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


def refuse_file_for_folder(path: Path) -> None:
    """An output folder's path that is a file, in one line: also checked before a command reads its inputs."""
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: exists and is a file, not a folder; choose another output path")


def ensure_dir(path: Path) -> Path:
    """Create `path` as a folder or explain in one line why it cannot be."""
    path = Path(path)
    refuse_file_for_folder(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{path}: cannot create folder ({err.strerror}); choose a writable location") from err
    if not os.access(path, os.W_OK):
        raise OutputError(f"{path}: folder is not writable; choose a writable location")
    return path


# A temp file of an atomic write: `.NAME.PID-RANDOM.tmp`; before the pid was in the name, `.NAME.RANDOM.tmp`.
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?:(?P<pid>\d+)-)?[a-z0-9_]{8}\.tmp$")
# A temp file without a pid is only taken as abandoned when nothing has written it for this long.
STALE_UNNAMED_TEMP_S = 3600.0


@contextmanager
def _naming(path: Path) -> Iterator[None]:
    """An OSError while writing `path` (ENOSPC from write or fsync names no file) as one line naming it."""
    try:
        yield
    except OSError as err:
        raise OutputError(
            f"{path}: cannot write ({err.strerror or err}); free some space or choose another location"
        ) from err


class _Writer:
    """The temp file's handle, whose write errors name the file being written."""

    def __init__(self, handle: IO, path: Path):
        self._handle, self._path = handle, path

    def write(self, data):
        with _naming(self._path):
            return self._handle.write(data)

    def __getattr__(self, name: str):
        return getattr(self._handle, name)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    except OverflowError:  # no process can have it
        return False
    return True


def remove_stale_temps(path: Path) -> list[Path]:
    """Delete the temp files that killed atomic writes of `path` left beside it: those whose writer's pid is
    no longer running, and old-style ones (no pid) untouched for STALE_UNNAMED_TEMP_S. A live writer's temp,
    and every other file, is left alone. A wrong guess (a writer on another host or in another pid namespace)
    costs that writer its rename, never a file: a target is only ever replaced whole. Returns what was removed."""
    removed = []
    try:
        names = os.listdir(path.parent)
    except OSError:
        return removed
    for name in names:
        match = _TEMP.match(name)
        if match is None or match["name"] != path.name:
            continue
        temp = path.parent / name
        try:
            if match["pid"] is not None:
                stale = not _pid_alive(int(match["pid"]))
            else:
                stale = time.time() - temp.stat().st_mtime > STALE_UNNAMED_TEMP_S
            if stale:
                temp.unlink()
                removed.append(temp)
        except OSError:  # gone already, or not ours to remove: leave it
            continue
    return removed


def _close_quietly(handle: IO) -> None:
    try:
        handle.close()
    except OSError:  # closing flushes again; the error that ended the write is the one reported
        pass


def refuse_folder_for_store(path: Path) -> None:
    """A new feature store's path (`extract -o`, `label -o`) that is a folder: one line giving a file path in it."""
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give the feature store's file path, e.g. {path / 'feats.json'}")


def _temp_beside(path: Path) -> tuple[int, str]:
    """A new temp file in `path`'s folder, named so that `remove_stale_temps` knows it (those that killed writes
    of `path` left behind are removed first): its descriptor and name."""
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give a file path")
    ensure_dir(path.parent)
    remove_stale_temps(path)
    try:
        return tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp")
    except OSError as err:
        raise OutputError(f"{path}: cannot write ({err.strerror}); choose a writable location") from err


def _commit(fd: int, tmp: str, path: Path) -> None:
    """The temp file's contents made durable, then renamed over `path`, then the rename made durable."""
    with _naming(path):
        os.fchmod(fd, FILE_MODE)
        os.fsync(fd)
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


@contextmanager
def atomic_open(path: Path, mode: str = "wb") -> Iterator[IO]:
    """A handle on a temp file in `path`'s folder; on a clean exit it is fsynced and renamed over `path`
    (then the folder is fsynced), on any error removed: readers see the old file or the new one, never half.
    Temp files that killed writes of `path` left behind are removed first; OS errors name `path`."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    handle = None
    try:
        handle = os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"}))
        yield _Writer(handle, path)
        with _naming(path):
            handle.flush()
        _commit(handle.fileno(), tmp, path)
        handle.close()
    except BaseException:
        if handle is not None:
            _close_quietly(handle)
        else:
            os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """`atomic_open` for a writer that takes a file name rather than a handle (torch.hub's downloads): the temp
    file's path, which the block writes or replaces; on a clean exit it is renamed over `path`, on any error
    removed, so `path` keeps its old contents until the block has succeeded."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    os.close(fd)
    try:
        yield Path(tmp)
        with _naming(path):
            fd = os.open(tmp, os.O_RDONLY)
        try:
            _commit(fd, tmp, path)
        finally:
            os.close(fd)
    finally:
        Path(tmp).unlink(missing_ok=True)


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


def dump_json(data: BaseModel | dict | list, indent: int | None = 1) -> str:
    """JSON text, refusing NaN and infinities (ValueError): pydantic would write them as null, json as NaN,
    and neither is a plain finite number that every reader accepts."""
    plain = data.model_dump(mode="json") if isinstance(data, BaseModel) else data
    return json.dumps(plain, indent=indent, ensure_ascii=False, allow_nan=False) + "\n"


def atomic_write_json(path: Path, data: BaseModel | dict | list) -> None:
    try:
        text = dump_json(data)
    except ValueError as err:
        raise OutputError(
            f"{path}: not written: a value is NaN or infinite, which JSON cannot hold; please report this bug"
        ) from err
    atomic_write_text(path, text)


def read_json(path: Path, what: str = "file", fix: str = ""):
    """Parse JSON or raise one line naming the file and the position of the problem; `fix`, where given, says what
    to do next when the file is missing or a folder."""
    path = Path(path)
    then = f"; {fix}" if fix else ""
    if not path.exists():
        raise InputError(f"{path}: no such {what}{then}")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {what} (JSON){then}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:  # a video or a checkpoint given for a JSON file
        raise InputError(
            f"{path}: not a {what}: not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start}){then}"
        ) from err
    except OSError as err:
        raise InputError(f"{path}: cannot read {what} ({err})") from err
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from err


def first_problem(err: ValidationError) -> str:
    """The first problem, as `field 'field.path': message (+N more)`."""
    first = err.errors()[0]
    where = ".".join(str(part) for part in first["loc"]) or "<top level>"
    more = f" (+{err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"field '{where}': {first['msg']}{more}"


def validation_message(path: Path | str, err: ValidationError) -> str:
    """`file: field 'field.path': message (+N more)`."""
    return f"{path}: {first_problem(err)}"


def validate(path: Path, model: type[M], data) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise SchemaError(validation_message(path, err)) from err


def _json_object(line: bytes) -> dict | None:
    """One whole sidecar line as an object, or None when it is cut, not UTF-8, not JSON or not an object."""
    if not line.endswith(b"\n"):
        return None
    try:
        row = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return row if isinstance(row, dict) else None


def load_artifact(path: Path, model: type[M], what: str = "file") -> M:
    return validate(Path(path), model, read_json(path, what))


class Sidecar:
    """Append-only JSON-lines file of objects, each line written and fsynced whole, so a kill loses at most the
    lines in flight.

    Reading keeps the lines up to the first one that is not a whole JSON object: cut (no newline), not UTF-8,
    not JSON, or JSON but not an object (`[1, 2]`, `"x"`). That line and every one after it are a torn tail
    (a kill or crash mid-append): dropped, and cut off before the next append, so what they held is redone.
    The exception is line 1, the header: a whole line 1 that is not an object means the file is not a sidecar
    at all (someone else's file under this name), which is an error, never silently replaced."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._scanned = False

    def read(self) -> list[dict]:
        return self._scan()[0]

    def _scan(self) -> tuple[list[dict], int]:
        """The rows of the good part and its length in bytes."""
        rows: list[dict] = []
        good = 0
        if not self.path.exists():
            return rows, good
        with open(self.path, "rb") as handle:
            for line in handle:
                row = _json_object(line)
                if row is None:
                    if not rows and line.endswith(b"\n"):
                        raise OutputError(
                            f"{self.path}: line 1 is not a JSON object, so this is not a resume file; "
                            "remove it or pass --overwrite"
                        )
                    break
                rows.append(row)
                good += len(line)
        return rows, good

    def append(self, rows: list[dict]) -> None:
        if not rows:
            return
        self._cut_torn_tail()
        payload = "".join(json.dumps(row) + "\n" for row in rows).encode("utf-8")
        self._scanned = False  # until the write is known whole
        with _naming(self.path), open(self.path, "ab") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        self._scanned = True

    def _cut_torn_tail(self) -> None:
        """The whole file is scanned once (bad lines may sit before the end); after this object's own whole
        appends only a cut last line is possible, which the last byte shows."""
        if not self.path.exists():
            return
        if self._scanned:
            with open(self.path, "rb") as handle:
                handle.seek(0, os.SEEK_END)
                if handle.tell() == 0:
                    return
                handle.seek(-1, os.SEEK_END)
                if handle.read(1) == b"\n":
                    return
        good = self._scan()[1]
        if good != self.path.stat().st_size:
            os.truncate(self.path, good)
        self._scanned = True

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
