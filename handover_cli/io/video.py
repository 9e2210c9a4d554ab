"""The one place videos are opened: probing, choosing frames (`--every` / `--fps` / `--start` / `--end`)
and decoding them in order, robust to containers whose frame count lies and to truncated files.

Frame selection is a fixed grid in video time, then cut to the [start, end) window:
- `every=N` keeps the frames whose index is a multiple of N (0, N, 2N, ...; the paper kept every 10th),
  so a window keeps the same frames, with the same names, as a run over the whole video;
- `fps=F` keeps, for each tick k/F seconds (k = 0, 1, ...), the first frame at or after the tick;
  a frame is kept once even when F exceeds the video's rate;
- `every` and `fps` are mutually exclusive (`every` stays 1 when `fps` is given).
A frame's time is `index / fps`, with fps the container's nominal rate (exact for constant-rate video).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import count, takewhile
from pathlib import Path

# FFmpeg prints its own warnings straight to fd 2, which would break the one-line error rule.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from handover_cli.config import EVERY, MIN_FRAME_RATE  # noqa: E402
from handover_cli.errors import ConfigError, InputError  # noqa: E402

VIDEO_EXTENSIONS = frozenset(
    {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".3gp", ".ts", ".mts", ".ogv"}
)

# Slack for float rounding, so a frame that falls exactly on a tick or a window bound is not lost.
_EPS = 1e-6
# Containers without a stored count (mkv, webm) estimate it from duration x fps, which can be one frame
# high; a shortfall of at most this many frames is taken as that estimate, not as damage.
COUNT_TOLERANCE = 1
# Bounds of the frame-selection options (`probe_video` takes no video above 1000 frames per second).
MAX_EVERY = 1_000_000
MIN_FPS, MAX_FPS = 1e-4, 1000.0
MAX_SECONDS = 1e7


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    fps: float
    frame_count: int
    width: int
    height: int

    @property
    def duration_s(self) -> float:
        return self.frame_count / self.fps


class TruncatedVideoError(InputError):
    """The decoder ran dry before the frame count the container declares (truncated or damaged file).

    Raised by the frame iterator only after every decodable frame was yielded, so a consumer has
    already handled (and can keep) those frames; `decoded` is how many frames did decode."""

    def __init__(self, info: VideoInfo, decoded: int):
        self.info = info
        self.decoded = decoded
        end = math.floor(decoded / info.fps * 100) / 100  # rounded down, so the hint stops before the damage
        super().__init__(
            f"{info.path}: {truncation(decoded, info.frame_count)}; "
            f"re-encode it, or pass --end {end:.2f} to keep the frames that decode"
        )


def truncation(decoded: int, frame_count: int) -> str:
    """How a video that decodes short of its declared frame count is reported (predict of a file or a --source)."""
    return f"video is truncated or corrupt: only {decoded} of its {frame_count} frames decode"


def open_capture(*source) -> cv2.VideoCapture:
    """`cv2.VideoCapture(*source)` with OpenCV's own warnings on a failed open (lines on fd 2) silenced: the
    caller's error line says what failed."""
    previous = cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return cv2.VideoCapture(*source)
    finally:
        cv2.utils.logging.setLogLevel(previous)


def _open(path: Path) -> cv2.VideoCapture:
    # FFmpeg only: the fallback backends (OpenCV's own AVI reader, image sequences) print to fd 2 and would
    # take a still image for a video.
    capture = open_capture(str(path), cv2.CAP_FFMPEG)
    if not capture.isOpened():
        capture.release()
        raise InputError(f"{path}: cannot be read as a video (corrupt, or not a video file); check or re-encode it")
    return capture


def probe_video(path: Path) -> VideoInfo:
    """Frame rate, declared frame count and size; fails in one line if the file is not a usable video."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such video file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a video file")
    if path.suffix.lower() not in VIDEO_EXTENSIONS:
        raise InputError(
            f"{path}: not a video file (extension {path.suffix or 'none'!r}); "
            f"videos end in {', '.join(sorted(VIDEO_EXTENSIONS))}"
        )
    capture = _open(path)
    try:
        fps = capture.get(cv2.CAP_PROP_FPS)
        frame_count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        # From the least fps a frames manifest may hold (a slower video could be sliced but not read back).
        if not (math.isfinite(fps) and MIN_FRAME_RATE <= fps <= MAX_FPS):
            raise InputError(f"{path}: video has no usable frame rate ({fps}); re-encode it at a constant frame rate")
        ok, first = capture.read()
        if not ok:
            if frame_count <= 0:
                raise InputError(f"{path}: video has no frames; record or export it again")
            raise InputError(f"{path}: no frame of this video decodes (corrupt); check or re-encode it")
        if frame_count <= 0:
            # No count in the container (streams, some webm): count by decoding, which is exact.
            frame_count = 1
            while capture.grab():
                frame_count += 1
    finally:
        capture.release()
    # The size of a decoded frame, not the header's: rotation metadata is applied while decoding.
    height, width = first.shape[:2]
    return VideoInfo(path=path, fps=float(fps), frame_count=frame_count, width=width, height=height)


def check_selection(every: int = EVERY, fps: float | None = None, start: float | None = None, end: float | None = None):
    """Reject option values and combinations that select nothing sensible, naming the option. The bounds keep
    the frame arithmetic finite: a huge --fps makes endless ticks per frame, a tiny one or an infinite time
    overflows."""
    if every < 1:
        raise ConfigError("every", "must be at least 1", every)
    if every > MAX_EVERY:
        raise ConfigError("every", f"must be at most {MAX_EVERY}", every)
    if fps is not None:
        if not (math.isfinite(fps) and fps > 0):
            raise ConfigError("fps", "must be a positive number", fps)
        if not MIN_FPS <= fps <= MAX_FPS:
            raise ConfigError("fps", f"must be between {MIN_FPS:g} and {MAX_FPS:g} frames per second", fps)
        if every != 1:
            raise InputError(
                "--every and --fps cannot be combined: --every keeps every Nth frame, --fps resamples by time"
            )
    if start is not None and not start >= 0:
        raise ConfigError("start", "must be at least 0 seconds", start)
    for option, value in (("start", start), ("end", end)):
        if value is not None and value > MAX_SECONDS:
            raise ConfigError(option, f"must be at most {MAX_SECONDS:g} seconds", value)
    if end is not None and not end > (start or 0.0):
        raise ConfigError("end", f"must be after --start ({start or 0.0:g})", end)


def _index_stream(
    video_fps: float, every: int, fps: float | None, start: float | None, end: float | None
) -> Iterator[int]:
    """The selected frame indices in increasing order, without an upper bound when `end` is None."""
    start = start or 0.0
    first = max(0, math.ceil(start * video_fps - _EPS))
    stop = math.inf if end is None else end * video_fps - _EPS
    if fps is None:
        candidates = count(math.ceil(first / every) * every, every)
    else:
        ticks = count(math.ceil(start * fps - _EPS))
        candidates = (max(first, math.ceil(k * video_fps / fps - _EPS)) for k in ticks)
    last = -1
    for index in takewhile(lambda i: i < stop, candidates):
        if index > last:
            last = index
            yield index


def select_indices(
    info: VideoInfo, every: int = EVERY, fps: float | None = None, start: float | None = None, end: float | None = None
) -> list[int]:
    """The indices `iter_video_frames` will yield for this video, given its declared frame count."""
    check_selection(every, fps, start, end)
    return list(takewhile(lambda i: i < info.frame_count, _index_stream(info.fps, every, fps, start, end)))


class VideoFrames:
    """Iterator of `(index, time_s, rgb)` over the selected frames, decoded in order.

    After the iteration ends, `complete` says whether the stream was read to its end (no `end` bound, or
    one past the video); then `decoded` is the true frame count, whatever the container claimed.
    A stream that ends short of its declared count raises TruncatedVideoError after its last good frame."""

    def __init__(self, info: VideoInfo, every: int, fps: float | None, start: float | None, end: float | None):
        check_selection(every, fps, start, end)
        self.info = info
        self.decoded = 0
        self.complete = False
        self._frames = self._decode(_index_stream(info.fps, every, fps, start, end))

    def __iter__(self) -> VideoFrames:
        return self

    def __next__(self) -> tuple[int, float, np.ndarray]:
        return next(self._frames)

    def close(self) -> None:
        self._frames.close()

    def _decode(self, wanted: Iterator[int]) -> Iterator[tuple[int, float, np.ndarray]]:
        capture = _open(self.info.path)
        try:
            for target in wanted:
                # grab() decodes without the colour conversion; only kept frames are retrieved.
                while self.decoded <= target:
                    if not capture.grab():
                        self._ran_dry()
                        return
                    self.decoded += 1
                ok, bgr = capture.retrieve()
                if not ok:
                    self.decoded -= 1
                    self._ran_dry()
                    return
                yield target, target / self.info.fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            capture.release()

    def _ran_dry(self) -> None:
        self.complete = True
        if self.decoded < self.info.frame_count - COUNT_TOLERANCE:
            raise TruncatedVideoError(self.info, self.decoded)


def iter_video_frames(
    path: Path,
    every: int = EVERY,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    *,
    info: VideoInfo | None = None,
) -> VideoFrames:
    """Decode the selected frames of one video as RGB uint8 HxWx3; pass `info` to skip a second probe."""
    return VideoFrames(info or probe_video(Path(path)), every, fps, start, end)
