"""Where `predict` writes: its JSON lines go to stdout (each line flushed, a closed pipe stopping the run quietly)
or to a file written whole or not at all, and its annotated frames to `--annotate DIR`, one picture per image input
or one mp4 per video, whose frame rate comes from the frames' timestamps.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from handover_cli.errors import OutputError
from handover_cli.io.store import atomic_open, ensure_dir
from handover_cli.render.drawing import annotate_frame
from handover_cli.schemas import FrameRecord

# Frames per second of an annotated video whose frames carry no timestamps.
FALLBACK_FPS = 10.0


@contextmanager
def output_stream(path: Path | None, stdout: bool = True) -> Iterator[TextIO | None]:
    """stdout (each line flushed, for a consumer reading live; None with `stdout=False`: the lines go elsewhere,
    the Python API's), or FILE written to a temporary file in the same folder and renamed on success: FILE is
    never left half-written."""
    if path is None:
        yield _Flushing(sys.stdout) if stdout else None
        return
    if Path(path).is_dir():
        raise OutputError(f"{path}: is a folder; give a file path for -o")
    with atomic_open(path, "w") as handle:
        yield handle


class ReaderGone(Exception):
    """stdout's reader closed the pipe (`handover predict ... | head`): stop, without an error."""


class _Flushing:
    def __init__(self, stream: TextIO):
        self.stream = stream

    def write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except BrokenPipeError as err:
            # Point fd 1 at /dev/null so that the interpreter's final flush does not fail again.
            with contextlib.suppress(AttributeError, OSError, ValueError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), self.stream.fileno())
            raise ReaderGone from err


class Annotator:
    """Writes annotated frames: `DIR/<video>_<frame>.jpg` per image, or `DIR/<video>.mp4` per video input."""

    def __init__(self, folder: Path):
        self.folder = ensure_dir(Path(folder))
        self._videos: dict[str, _VideoOut] = {}
        self.written = 0

    def image(self, record: FrameRecord, image: np.ndarray, probability: float | None, decision: int | None):
        name = f"{_safe(record.video_name)}_{record.frame:06d}.jpg"
        path = self.folder / name
        drawn = annotate_frame(image, record, probability, decision)
        if not cv2.imwrite(str(path), cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR)):
            raise OutputError(f"{path}: cannot write the annotated image; choose a writable --annotate folder")
        self.written += 1

    def video_frame(self, record: FrameRecord, image: np.ndarray, probability: float | None, decision: int | None):
        if record.video_name not in self._videos:
            self._videos[record.video_name] = _VideoOut(self.folder / f"{_safe(record.video_name)}.mp4")
        self._videos[record.video_name].add(record.time_s, annotate_frame(image, record, probability, decision))
        self.written += 1

    def close(self) -> None:
        for video in self._videos.values():
            video.close()
        self._videos.clear()


class _VideoOut:
    """An mp4 whose frame rate comes from the first two frames' timestamps (the slicing stride), written under
    a temporary name and renamed when complete."""

    def __init__(self, path: Path):
        self.path = path
        self.tmp = path.with_name(f".{path.stem}.tmp.mp4")
        self._first: tuple[float | None, np.ndarray] | None = None
        self._writer: cv2.VideoWriter | None = None

    def add(self, time_s: float | None, frame: np.ndarray) -> None:
        if self._writer is None and self._first is None:
            self._first = (time_s, frame)
            return
        if self._writer is None:
            first_time, first_frame = self._first
            fps = 1.0 / (time_s - first_time) if first_time is not None and time_s and time_s > first_time else None
            self._open(first_frame, fps or FALLBACK_FPS)
            self._write(first_frame)
            self._first = None
        self._write(frame)

    def _open(self, frame: np.ndarray, fps: float) -> None:
        height, width = frame.shape[:2]
        self._writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not self._writer.isOpened():
            raise OutputError(f"{self.path}: cannot write an mp4 here; choose a writable --annotate folder")
        self._size = (width, height)

    def _write(self, frame: np.ndarray) -> None:
        if (frame.shape[1], frame.shape[0]) != self._size:
            frame = cv2.resize(frame, self._size)
        self._writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self._first is not None:
            self._open(self._first[1], FALLBACK_FPS)
            self._write(self._first[1])
        if self._writer is not None:
            self._writer.release()
            os.replace(self.tmp, self.path)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
