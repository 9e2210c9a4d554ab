"""Atomic writes, validated loads, hashes, and the append-only sidecar that makes long stages resumable."""

from __future__ import annotations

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
