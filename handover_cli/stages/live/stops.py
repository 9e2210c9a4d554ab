"""SIGTERM (how systemd and docker stop a service) as a live run's stop: `sigterm_stops` sets the handler, and a
stop raises `Terminated` where Ctrl-C's KeyboardInterrupt would be, so that the run ends the same way. Nothing
heavy is imported here: the command line sets the handler before the imports that take seconds."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be, so that the run ends the same way."""


class SigtermStops:
    """The SIGTERM handler of a live run. Until `arm` a signal is held (the imports and checks go on, and the run
    stops as it starts); armed, the first one raises Terminated in the main thread; later ones, and any after
    `disarm` (the run is ending anyway), are ignored so that the output is finished."""

    def __init__(self):
        self.state, self.held = "holding", False

    def __call__(self, signum, frame) -> None:
        if self.state == "armed":
            self.state = "disarmed"
            raise Terminated
        self.held = self.held or self.state == "holding"

    def arm(self) -> None:
        if self.state == "holding":
            self.state = "armed"
            if self.held:
                self(signal.SIGTERM, None)

    def disarm(self) -> None:
        self.state = "disarmed"


@contextlib.contextmanager
def sigterm_stops() -> Iterator[SigtermStops]:
    """A SigtermStops as the SIGTERM handler for the block, the previous one put back after; the one already set
    when there is one (the command line's). Only the main thread can set a handler: elsewhere it is never called."""
    previous = signal.getsignal(signal.SIGTERM)
    if isinstance(previous, SigtermStops):
        yield previous
        return
    stops = SigtermStops()
    if threading.current_thread() is not threading.main_thread():
        yield stops
        return
    signal.signal(signal.SIGTERM, stops)
    try:
        yield stops
    finally:  # None: a handler set outside Python
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
