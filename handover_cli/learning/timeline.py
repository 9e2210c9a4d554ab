"""Time on every frame: windows, smoothing and the stream protocol measure seconds, not processed frames.

A frame's time is its `time_s` (slice's manifest: frame index / the video's fps; a live source: its clock). A frame
without one (the authors' legacy store, a plain folder of images) is given frame number / `frame_rate`, 30 unless
told (`--frame-rate`), and the command says so in one notice.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from handover_cli.errors import InputError
from handover_cli.schemas import FrameRecord

# Float slack when comparing times: a frame exactly W seconds older is outside a W-second window, and a run that
# has held exactly a minimum duration switches.
TIME_SLACK = 1e-6
# The legacy kwan2020 store numbers frames of 30-fps videos (0, 10, 20, ...: every tenth frame).
DEFAULT_FRAME_RATE = 30.0


# Beyond any camera; past it the times of a legacy store's frame numbers round to nothing.
MAX_FRAME_RATE = 100_000.0


def check_frame_rate(frame_rate: float) -> None:
    if not (math.isfinite(frame_rate) and 0 < frame_rate <= MAX_FRAME_RATE):
        raise InputError(f"--frame-rate {frame_rate:g}: must be a number of frames per second above 0, at most 100000")


def fill_times(records: Iterable[FrameRecord], frame_rate: float = DEFAULT_FRAME_RATE) -> int:
    """Give every record without a `time_s` frame / `frame_rate`; how many were given one."""
    filled = 0
    for record in records:
        if record.time_s is None:
            record.time_s = record.frame / frame_rate
            filled += 1
    return filled


def times_notice(where: str, filled: int, total: int, frame_rate: float) -> str:
    return (
        f"{where}: {filled} of {total} frames carry no time; time_s = frame number / {frame_rate:g} "
        "(--frame-rate to change)"
    )
