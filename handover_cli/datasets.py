"""The dataset registry: public datasets the toolkit downloads for its users (pinned URL, sha256, size) and
`fetch`, the only code here that touches the network. Files are downloaded, never redistributed."""

from __future__ import annotations

import hashlib
import http.client
import json
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.table import Table

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import ConfigError, HandoverError, InputError, first_line
from handover_cli.io.store import atomic_open, sha256_file

DEFAULT_ROOT = Path("datasets")
CHUNK = 1 << 16
# The whole download's limit (`--deadline`), whatever the server does: a trickle of bytes never trips a read timeout.
DEFAULT_DEADLINE_S = 600.0


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    url: str
    sha256: str
    size: int
    file_name: str
    description: str

    def path(self, root: Path = DEFAULT_ROOT) -> Path:
        return Path(root) / self.name / self.file_name


DATASETS: dict[str, DatasetSpec] = {
    spec.name: spec
    for spec in (
        DatasetSpec(
            "kwan2020",
            "https://raw.githubusercontent.com/junwenkwan/human-robot-handover/"
            "92b458d2124de17f6de5e9b28d881d834f21ff59/json/post_processing.json",
            "34b6af8807544ad6596f4a264b7f88d73a8f16897eff2b658151811aca9de1d6",
            3_589_230,
            "post_processing.json",
            "Kwan, Tan & Cosgun's released feature store: 25 videos, 2,358 frames, authors' release, "
            "no licence stated: downloaded, never redistributed",
        ),
    )
}


def spec(name: str) -> DatasetSpec:
    if name not in DATASETS:
        raise InputError(f"unknown dataset {name!r}; known datasets: {', '.join(DATASETS)}")
    return DATASETS[name]


def _describe(size: int, digest: str) -> str:
    return f"{size} bytes, sha256 {digest}"


def _check_present(item: DatasetSpec, path: Path) -> str | None:
    """None when the file at `path` is the pinned one, else what it is instead (for the refusal line)."""
    size, digest = path.stat().st_size, sha256_file(path)
    return None if (size, digest) == (item.size, item.sha256) else _describe(size, digest)


@dataclass(frozen=True)
class DatasetStatus:
    name: str
    file: str
    size_bytes: int
    sha256: str
    status: str  # present (verified) | missing | mismatch (a file of another size or hash)
    path: str
    url: str
    description: str


def status(root: Path = DEFAULT_ROOT) -> list[DatasetStatus]:
    rows = []
    for item in DATASETS.values():
        path = item.path(root)
        state = "missing" if not path.is_file() else "present" if _check_present(item, path) is None else "mismatch"
        rows.append(
            DatasetStatus(
                item.name, item.file_name, item.size, item.sha256, state, str(path), item.url, item.description
            )
        )
    return rows


TSV_COLUMNS = ("name", "file", "size_bytes", "sha256", "status", "path", "url", "description")


def list_datasets(root: Path = DEFAULT_ROOT, reporter: Reporter = QUIET) -> list[DatasetStatus]:
    """Each known dataset, where it goes and whether it is present (`handover datasets list`); a table for humans
    on stderr."""
    rows = status(root)
    table = Table(title="datasets")
    table.add_column("dataset", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("MiB", justify="right", no_wrap=True)
    table.add_column("path", overflow="fold")
    table.add_column("what", overflow="fold")
    colour = {"present": "green", "missing": "red", "mismatch": "yellow"}
    for row in rows:
        state = f"[{colour[row.status]}]{row.status}[/{colour[row.status]}]"
        table.add_row(row.name, state, f"{row.size_bytes / 2**20:.1f}", row.path, row.description)
    reporter.print(table)
    return rows


def datasets_text(rows: Sequence[DatasetStatus], as_json: bool = False) -> str:
    """What `handover datasets list` prints on stdout: TSV with a header (or JSON)."""
    if as_json:
        return json.dumps([asdict(row) for row in rows], indent=2) + "\n"
    lines = ["\t".join(TSV_COLUMNS)]
    lines += ["\t".join(str(value) for value in asdict(row).values()) for row in rows]
    return "\n".join(lines) + "\n"


def find_dataset(name: str, roots: Sequence[Path] = (DEFAULT_ROOT,)) -> Path | None:
    """The dataset's file under the first of `roots` where it is present and verified, else None."""
    item = spec(name)
    for root in roots:
        path = item.path(root)
        if path.is_file() and _check_present(item, path) is None:
            return path
    return None


@dataclass(frozen=True)
class FetchResult:
    name: str
    path: Path
    status: str  # fetched | present


def _reason(err: BaseException) -> str:
    """A network failure in a few words: `HTTP 404 Not Found`, `Connection refused`, `timed out`."""
    if isinstance(err, urllib.error.HTTPError):
        # A redirect loop's reason is urllib's three-line explanation: its first line says it.
        return f"HTTP {err.code} {first_line(OSError(err.reason))}"
    if isinstance(err, urllib.error.URLError):
        err = err.reason if isinstance(err.reason, BaseException) else OSError(str(err.reason))
    if isinstance(err, TimeoutError):
        return "timed out"
    return (err.strerror if isinstance(err, OSError) else None) or str(err) or type(err).__name__


def _unreachable(item: DatasetSpec, source: str, path: Path, err: BaseException) -> HandoverError:
    return HandoverError(
        f"cannot download {item.name} from {source} ({_reason(err)}); check the network, "
        f"or download it elsewhere and copy it to {path}"
    )


class _Clock:
    """One fetch's `--deadline`, over every connection it opens (each redirect's too). urllib's timeout bounds
    each wait for the server, so a server that sends a byte now and then never trips it: when the time is up,
    the clock shuts its connections down, which ends whatever read is waiting on one."""

    def __init__(self, seconds: float):
        self.seconds, self._ends = seconds, time.monotonic() + seconds
        self._lock, self._cut, self._sockets = threading.Lock(), False, []
        self._timer = threading.Timer(seconds, self._cut_all)
        self._timer.daemon = True

    def __enter__(self) -> _Clock:
        self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self._timer.cancel()
        with self._lock:
            for sock in self._sockets:
                sock.close()
            self._sockets.clear()

    @property
    def expired(self) -> bool:
        return time.monotonic() >= self._ends

    def left(self) -> float:
        """The seconds still to go; a TimeoutError when there are none."""
        left = self._ends - time.monotonic()
        if left <= 0:
            raise TimeoutError("the --deadline has passed")
        return left

    def watch(self, sock: socket.socket) -> None:
        # A duplicate, so the clock can shut the connection down (for every descriptor of it, the TLS layer's
        # too) without racing the connection's own close.
        with self._lock:
            self._sockets.append(sock.dup())
            if self._cut:
                _shut(self._sockets[-1])

    def _cut_all(self) -> None:
        with self._lock:
            self._cut = True
            for sock in self._sockets:
                _shut(sock)


def _shut(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass  # the server has closed it already


class _Timed(http.client.HTTPConnection):
    """A connection on a `_Clock`: connecting waits at most the time left, and the clock can cut it."""

    clock: _Clock

    def connect(self) -> None:
        self.timeout = min(self.timeout, self.clock.left())
        super().connect()
        self.clock.watch(self.sock)


class _TimedTLS(http.client.HTTPSConnection, _Timed):
    """HTTPS over `_Timed.connect`, so the clock watches the socket before the TLS handshake runs on it."""


class _OnClock:
    """A urllib handler whose connections are on `clock`."""

    def __init__(self, clock: _Clock):
        super().__init__()
        self.clock = clock

    def do_open(self, http_class, req, **http_conn_args):
        timed = _TimedTLS if issubclass(http_class, http.client.HTTPSConnection) else _Timed

        def connection(*args, **kwargs) -> _Timed:
            made = timed(*args, **kwargs)
            made.clock = self.clock
            return made

        return super().do_open(connection, req, **http_conn_args)


class _HTTP(_OnClock, urllib.request.HTTPHandler):
    pass


class _HTTPS(_OnClock, urllib.request.HTTPSHandler):
    pass


def fetch(
    name: str,
    root: Path = DEFAULT_ROOT,
    url: str | None = None,
    timeout: float = 60.0,
    reporter: Reporter = QUIET,
    deadline: float = DEFAULT_DEADLINE_S,
) -> FetchResult:
    """Download dataset `name` to `root/<name>/<file>` from `url` (default: its pinned URL), streamed into a temp
    file beside the target and hashed while written; only a file with the pinned size and sha256 is renamed
    into place. A file already there is checked, never overwritten. `timeout` bounds each wait for the server,
    `deadline` the whole download, from connecting through redirects to the last byte (seconds)."""
    item = spec(name)
    path = item.path(root)
    if url is not None and not url.strip():
        raise InputError("--url '': empty; give a mirror's URL, or leave --url out for the pinned one")
    if not 0 < deadline <= 10**6:
        raise ConfigError("deadline", "must be more than 0 and at most 1000000 seconds", deadline)
    source = url or item.url
    if path.is_file():
        found = _check_present(item, path)
        if found is not None:
            raise InputError(
                f"{path}: present but not the pinned {item.name} file ({found}; expected "
                f"{_describe(item.size, item.sha256)}); left as it is: move or delete it, then run "
                f"`handover datasets fetch {item.name}` again"
            )
        reporter.notice(f"{item.name}: already present at {path} (sha256 verified); nothing downloaded")
        return FetchResult(item.name, path, "present")
    with _Clock(deadline) as clock:
        _download(item, source, path, timeout, clock, reporter)
    reporter.notice(f"{item.name}: written to {path} (sha256 verified)")
    return FetchResult(item.name, path, "fetched")


def _download(item: DatasetSpec, source: str, path: Path, timeout: float, clock: _Clock, reporter: Reporter) -> None:
    def failed(err: BaseException, size: int | None = None) -> HandoverError:
        if clock.expired:  # whatever broke, the clock cut it
            done = "no answer within" if size is None else f"{size} of {item.size} bytes after"
            err = ConnectionError(f"{done} the {clock.seconds:.15g} s --deadline")  # .15g: never 1e+06
        return _unreachable(item, source, path, err)

    try:
        response = urllib.request.build_opener(_HTTP(clock), _HTTPS(clock)).open(source, timeout=timeout)
    except ValueError as err:
        raise InputError(f"--url {source}: not a URL urllib can open ({err})") from err
    except (OSError, http.client.HTTPException) as err:
        raise failed(err) from err
    reporter.notice(f"{item.name}: downloading {source} to {path}")
    with response, atomic_open(path) as handle, reporter.progress(item.size, item.name, unit="bytes") as advance:
        digest, size = hashlib.sha256(), 0
        # One byte past the pinned size is enough to refuse, so a wrong URL cannot fill the disk.
        while size <= item.size:
            try:
                # read1: whatever has arrived (at most CHUNK), so a slow server still moves the bar.
                block = response.read1(min(CHUNK, item.size + 1 - size))
            except (OSError, http.client.HTTPException) as err:
                raise failed(err, size) from err
            if not block:
                break
            digest.update(block)
            handle.write(block)
            size += len(block)
            advance(len(block))
        if size <= item.size and (clock.expired or getattr(response, "length", None)):  # bytes that never came
            raise failed(ConnectionError(f"connection closed after {size} bytes"), size)
        if size != item.size or digest.hexdigest() != item.sha256:
            found = f"more than {item.size} bytes" if size > item.size else _describe(size, digest.hexdigest())
            raise InputError(
                f"{source}: not the pinned {item.name} file ({found}; expected {_describe(item.size, item.sha256)}); "
                f"nothing was kept: check --url, or copy the right file to {path}"
            )
