"""Live frame sources (a camera, a stream, a video file) and the latest-frame hand-over between the thread
that reads them and the pipeline.

A reader thread reads as fast as the source delivers and keeps only the newest frame; the pipeline takes it
when it is free, so it never works on a frame that waited behind others. A replaced frame is counted as
dropped. A file not played in real time is the exception: every frame is kept (the reader waits).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import cv2
import numpy as np

from handover_cli.errors import HandoverError, first_line
from handover_cli.io.video import COUNT_TOLERANCE, open_capture, truncation

Kind = Literal["camera", "stream", "file"]
# How long the end of a run waits for the reader thread's read in flight (a camera delivers within a frame).
STOP_WAIT = 1.0


class SourceFault(HandoverError):
    """The camera or stream is missing, stopped, stalled or sent a corrupt frame."""

    exit_code = 4


@dataclass(frozen=True)
class Captured:
    index: int  # position in the source, dropped frames included
    image: np.ndarray  # BGR, as OpenCV reads it
    wall: float  # Unix time when the read returned
    mono: float  # the monotonic clock then, for latencies
    time_s: float  # seconds into the source: a file's position, else since the first frame


class Source(Protocol):
    label: str  # how the user named it (`--camera 0`), for messages
    name: str  # the video_name of its records
    kind: Kind
    fps: float | None
    paced: bool  # frames come at the source's own rate (keep the newest), else as fast as they are taken

    def read(self) -> np.ndarray | None:
        """The next BGR frame, blocking; None when the source ended; raises when it failed."""

    def close(self) -> None: ...


class CaptureSource:
    """An OpenCV VideoCapture. `realtime`: a file is paced at its own frame rate, as a camera would deliver it."""

    def __init__(self, capture, label: str, name: str, kind: Kind, realtime: bool = False):
        self.capture, self.label, self.name, self.kind = capture, label, name, kind
        fps = capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and fps > 0 else None
        self.realtime = realtime and kind == "file" and self.fps is not None
        self.paced = kind != "file" or self.realtime
        # a file's declared frame count, to tell its end from a truncation (0: the container does not say)
        count = capture.get(cv2.CAP_PROP_FRAME_COUNT) if kind == "file" else 0
        self.declared = int(count) if np.isfinite(count) and count > 0 else 0
        self._started: float | None = None
        self._count = 0

    def read(self) -> np.ndarray | None:
        if self.realtime:
            self._started = time.monotonic() if self._started is None else self._started
            time.sleep(max(0.0, self._started + self._count / self.fps - time.monotonic()))
        ok, image = self.capture.read()
        if ok:
            self._count += 1
            return image
        if self._count < self.declared - COUNT_TOLERANCE:
            raise SourceFault(
                f"{self.label}: {truncation(self._count, self.declared)}; the lines of those frames are kept; "
                "re-encode it"
            )
        return None

    def close(self) -> None:
        self.capture.release()


def open_camera(index: int) -> CaptureSource:
    capture = open_capture(index)
    if not capture.isOpened():
        raise SourceFault(f"--camera {index}: no camera opens at this index; check that it is plugged in and free")
    return CaptureSource(capture, f"--camera {index}", f"camera{index}", "camera")


def open_stream(url: str, realtime: bool = False) -> CaptureSource:
    """An RTSP/HTTP stream, or a video file (played at its own frame rate with `realtime`)."""
    is_file = "://" not in url
    capture = open_capture(url)
    if not capture.isOpened():
        what = "no such video file, or not one OpenCV reads" if is_file else "cannot connect; check the URL"
        raise SourceFault(f"--source {url}: {what}")
    name = url.rstrip("/").rsplit("/", 1)[-1].rsplit(".", 1)[0] or "stream"
    return CaptureSource(capture, f"--source {url}", name, "file" if is_file else "stream", realtime)


def corrupt(image) -> str | None:
    """Why `image` is not a frame the models can take, or None."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        return f"not an 8-bit image ({type(image).__name__})"
    if image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        return f"shape {tuple(image.shape)} is not H x W x 3"
    return None


class Ended(Exception):
    """The source ended (`error` None) or failed."""

    def __init__(self, error: BaseException | None):
        super().__init__(first_line(error) if error is not None else "ended")
        self.error = error


class Stalled(Exception):
    """No frame arrived within the wait."""


class Latest:
    """The newest frame and how many were replaced before anyone took them. `lossless`: `put` waits instead."""

    def __init__(self, lossless: bool = False):
        self.lossless = lossless
        self.dropped = 0
        self._frame: Captured | None = None
        self._ended: Ended | None = None
        self._closed = False
        self._changed = threading.Condition()

    def put(self, frame: Captured) -> None:
        with self._changed:
            if self.lossless:
                self._changed.wait_for(lambda: self._frame is None or self._closed)
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self._changed.notify_all()

    def end(self, error: BaseException | None = None) -> None:
        with self._changed:
            self._ended = Ended(error)
            self._changed.notify_all()

    def take(self, timeout: float) -> Captured:
        """The newest frame (waiting up to `timeout` s); raises Ended once the source is done and nothing is left,
        Stalled when nothing came in time."""
        with self._changed:
            self._changed.wait_for(lambda: self._frame is not None or self._ended is not None, timeout)
            frame, self._frame = self._frame, None
            self._changed.notify_all()
        if frame is not None:
            return frame
        if self._ended is not None:
            raise self._ended
        raise Stalled

    def close(self) -> None:
        """Release a reader waiting in a lossless `put`."""
        with self._changed:
            self._closed = True
            self._changed.notify_all()


class Reader:
    """The thread that reads `source` into `latest` until the source ends or fails, or `stop` is called."""

    def __init__(self, source: Source, latest: Latest, clock: Callable[[], float] = time.monotonic):
        self.source, self.latest, self.clock = source, latest, clock
        self.read = 0
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"reader {source.label}", daemon=True)

    def start(self) -> Reader:
        self._thread.start()
        return self

    def stop(self) -> bool:
        """Ask the thread to end; whether it did within STOP_WAIT (a read may block on a stalled stream)."""
        self._stopping.set()
        self.latest.close()
        self._thread.join(STOP_WAIT)
        return not self._thread.is_alive()

    def _run(self) -> None:
        first = None
        try:
            while not self._stopping.is_set():
                image = self.source.read()
                if image is None:
                    break
                mono = self.clock()
                first = mono if first is None else first
                why = corrupt(image)
                if why is not None:
                    raise ValueError(f"frame {self.read} is corrupt: {why}")
                fps = self.source.fps if self.source.kind == "file" else None
                time_s = self.read / fps if fps else mono - first
                self.latest.put(Captured(self.read, image, time.time(), mono, time_s))
                self.read += 1
        except Exception as err:  # whatever the source raised: the pipeline reports it in one line
            self.latest.end(err)
            return
        self.latest.end()
