"""How `extract --ray` reaches Ray: a local Ray for the command, or a cluster at an address, in bounded time.

Left to itself, `ray.init(address=...)` retries a cluster that does not answer 20 times, each try up to 40 s,
printing a GCS warning every few seconds; and Ray 2.60 never sends a token to an address given explicitly, so a
cluster from `ray start --head` with token authentication on (the default once a token exists on the head)
fails the same way. Here an address is first reached by TCP (nothing listening: one line at once), Ray's own
waits are bounded to about `timeout` seconds, its connection warnings are kept off the terminal and read, and
a refusal for want of a token says what to set. A Ray Client connection whose server, started by the head for
this driver, dies as it starts is made again, up to `CLIENT_TRIES` in all.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator
from typing import IO
from urllib.parse import urlsplit

from handover_cli.console import QUIET
from handover_cli.errors import InputError, first_line

# Seconds to reach a cluster at an address before one error line.
CONNECT_TIMEOUT_S = 30.0
# What Ray's GCS client (C++, on stderr) and Ray Client (a debug log) say when the cluster wants a token this
# driver did not send, or another one.
AUTH_REFUSALS = ("InvalidAuthToken", "Unauthenticated", "Invalid or missing authentication token")
# What Ray says when RAY_AUTH_MODE=token and it finds no token to send.
NO_TOKEN = "no authentication token was found"
# What a Ray Client driver gets when the head's client server could not start this driver's server in time.
CLIENT_SERVER_FAILED = "Initialization failure from server"
# What it says besides when that server died as it started (the head's client server logs "SpecificServer startup
# failed", the server's own log empty): Ray's fault, not the driver's, which a new connection gets past, so up to
# CLIENT_TRIES connections are made before the error line.
CLIENT_SERVER_DIED = "Starting Ray client server failed"
CLIENT_TRIES = 3
WHERE_TOKEN = "the head's token (`ray get-auth-token` there) in RAY_AUTH_TOKEN or ~/.ray/auth_token"
# Ray Client's logger: its connection tries are logged there, at debug level.
CLIENT_LOGGER = "ray.util.client.worker"
INIT_OPTIONS = {"include_dashboard": False, "logging_level": logging.WARNING, "log_to_driver": False}


class _ServerDied(InputError):
    """The head's Ray Client server lost the process it started for this driver as that process started."""


def connect(
    ray, address: str | None, timeout: float = CONNECT_TIMEOUT_S, notice: Callable[[str], None] = QUIET.notice
) -> None:
    """`ray.init` for `address` (None: a local Ray started for this command), or one InputError line; `notice`
    says when a connection whose server died at its start is made again."""
    where = address or "local"
    if address is None:
        _init(ray, where, None)
        return
    endpoint = _endpoint(address)
    if endpoint is not None:
        _reach(where, *endpoint, timeout)
    for attempt in range(2, CLIENT_TRIES + 1):
        try:
            _init_at(ray, where, address, timeout)
            return
        except _ServerDied:
            notice(
                f"--ray {where}: the head's Ray Client server lost the process it started for this driver; "
                f"connecting again ({attempt} of {CLIENT_TRIES})"
            )
    _init_at(ray, where, address, timeout)


def _init_at(ray, where: str, address: str, timeout: float) -> None:
    """`ray.init` for a cluster's `address`, Ray's waits bounded, and what it logs (this try's) kept to word a
    failure with."""
    with (
        _bounded_waits(ray, timeout),
        _stderr_kept() as log,
        _client_log() as client_log,
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("ignore")  # Ray Client's "connection timed out" advice: the error line says it
        _init(ray, where, address, lambda: _read(log) + "\n".join(client_log))


def _init(ray, where: str, address: str | None, logged: Callable[[], str] = str) -> None:
    try:
        ray.init(address=address, **INIT_OPTIONS)
    except (ConnectionError, RuntimeError, ValueError, ray.exceptions.RayError) as err:
        said = f"{logged()}\n{err}"
        if NO_TOKEN in said:
            raise InputError(
                f"--ray {where}: RAY_AUTH_MODE=token, but no Ray token is set here; put {WHERE_TOKEN}"
            ) from err
        if any(sign in said for sign in AUTH_REFUSALS):
            raise InputError(_auth_line(where)) from err
        if CLIENT_SERVER_FAILED in said:
            refusal = _ServerDied if CLIENT_SERVER_DIED in said else InputError
            raise refusal(
                f"--ray {where}: the head's Ray Client server could not start a server for this driver; its "
                "ray_client_server*.err logs say why (a loaded head may need RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S "
                "above 30 there)"
            ) from err
        raise InputError(f"--ray {where}: cannot connect ({first_line(err)}); check the address") from err


def _auth_line(where: str) -> str:
    if os.environ.get("RAY_AUTH_MODE", "").lower() == "token":
        return f"--ray {where}: the cluster refused this driver's Ray token; use {WHERE_TOKEN}"
    return (
        f"--ray {where}: the cluster asks for a Ray token (token authentication); set RAY_AUTH_MODE=token, "
        f"with {WHERE_TOKEN}"
    )


def _endpoint(address: str) -> tuple[str, int] | None:
    """(host, port) of `HOST:PORT` or `ray://HOST:PORT`; None for `auto` or an address without a port (Ray
    reads or refuses those itself)."""
    if address == "auto":
        return None
    rest = address.split("://", 1)[1] if "://" in address else address
    try:
        parts = urlsplit(f"//{rest}")
        port = parts.port
    except ValueError as err:
        raise InputError(f"--ray {address}: give HOST:PORT, e.g. 10.0.0.5:6379, or ray://HOST:10001") from err
    return (parts.hostname, port) if parts.hostname and port else None


def _reach(where: str, host: str, port: int, timeout: float) -> None:
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except TimeoutError as err:
        raise InputError(
            f"--ray {where}: no answer from {host}:{port} in {timeout:g} s; check the address and that the "
            "cluster's port is open to this machine"
        ) from err
    except OSError as err:
        raise InputError(
            f"--ray {where}: nothing answers at {host}:{port} ({err.strerror or first_line(err)}); start the "
            "cluster (`ray start --head`) or check the address"
        ) from err


@contextlib.contextmanager
def _bounded_waits(ray, timeout: float) -> Iterator[None]:
    """Ray's GCS connection waits, for this `ray.init` only: one try of about `timeout` s, not 20 of 40 s (a
    setting the user gave is kept). Ray reads them from the environment when imported; `Config.initialize` is
    how Ray itself makes a running process read them again (as when it turns token authentication on)."""
    waits = {
        "RAY_gcs_server_port_wait_time_s": "1",  # tries
        "RAY_gcs_rpc_server_connect_timeout_s": "2",
        "RAY_py_gcs_connect_timeout_s": str(max(1, int(timeout) - 5)),
    }
    added = [name for name in waits if name not in os.environ]
    reread = getattr(getattr(ray, "_raylet", None), "Config", None)
    os.environ.update({name: waits[name] for name in added})
    try:
        if reread is not None:
            reread.initialize("")
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)
        if reread is not None:
            reread.initialize("")


@contextlib.contextmanager
def _stderr_kept() -> Iterator[IO[bytes]]:
    """File descriptor 2 into a file while Ray connects: its C++ client logs there, a line per retry."""
    with tempfile.TemporaryFile() as log:
        sys.stderr.flush()  # what was written before goes where it was meant to
        saved = os.dup(2)
        os.dup2(log.fileno(), 2)
        try:
            yield log
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def _read(log: IO[bytes]) -> str:
    log.seek(0)
    return log.read().decode("utf-8", "replace")


@contextlib.contextmanager
def _client_log() -> Iterator[list[str]]:
    """Ray Client's debug messages while it connects, kept in a list and off the terminal."""
    kept: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            kept.append(record.getMessage())

    logger = logging.getLogger(CLIENT_LOGGER)
    saved = logger.level, logger.propagate
    handler = Keep()
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    try:
        yield kept
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]
