"""Bounded read-ahead: zero-argument jobs run in a thread pool, a few ahead of their consumer, their results
handed over in order. `io.frame_sources` decodes frames this way, so decoding overlaps the models while memory stays
bounded by the look-ahead, and the consumer stopping early leaves no thread working on.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")

_END = object()


def run_ahead(jobs: Iterator[Callable[[], T]], workers: int, ahead: int) -> Iterator[T]:
    """Each job's result in job order, at most `ahead` jobs running or done but not yet consumed; an error of
    a job, or of the iterator giving them, is raised where its result would have come. Stopping early (or an
    error) cancels the jobs not started."""
    pending: queue.Queue = queue.Queue(maxsize=ahead)
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="handover-decode")

    def put(item) -> bool:
        while not stop.is_set():
            try:
                pending.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def feed() -> None:
        try:
            for job in jobs:
                if not put(pool.submit(job)):
                    return
        except BaseException as err:  # handed to the consumer, which raises it
            put(err)
            return
        put(_END)

    feeder = threading.Thread(target=feed, name="handover-frames", daemon=True)
    feeder.start()
    try:
        while True:
            item = pending.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            future: Future = item
            yield future.result()
    finally:
        stop.set()
        pool.shutdown(wait=False, cancel_futures=True)
