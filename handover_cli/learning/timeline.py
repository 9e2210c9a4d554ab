"""Time on every frame: windows, smoothing and the stream protocol measure seconds, not processed frames.

A frame's time is its `time_s` (slice's manifest: frame index / the video's fps; a live source: its clock). A frame
without one (the authors' legacy store, a plain folder of images) is given frame number / `frame_rate`, 30 unless
told (`--frame-rate`), and the command says so in one notice.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from handover_cli.config import DEFAULT_FRAME_RATE, MAX_FRAME_RATE, MAX_TIME_S, MIN_FRAME_RATE
from handover_cli.errors import InputError
from handover_cli.schemas import FrameRecord

# Float slack when comparing times: a frame exactly W seconds older is outside a W-second window, and a run that
# has held exactly a minimum duration switches.
TIME_SLACK = 1e-6


def check_frame_rate(frame_rate: float) -> None:
    if not (math.isfinite(frame_rate) and MIN_FRAME_RATE <= frame_rate <= MAX_FRAME_RATE):
        raise InputError(
            f"--frame-rate {repr(frame_rate).removesuffix('.0')}: must be {MIN_FRAME_RATE:g} to {MAX_FRAME_RATE:g} "
            "frames per second (one frame in 1000 s to beyond any camera)"
        )


def fill_times(records: Iterable[FrameRecord], frame_rate: float = DEFAULT_FRAME_RATE) -> int:
    """Give every record without a `time_s` frame / `frame_rate`; how many were given one. A video's frames are
    all timed or none are (`schemas.load` refuses a store that mixes them), so filled times increase with the
    frame number as given ones do."""
    filled = 0
    for record in records:
        if record.time_s is None:
            time_s = record.frame / frame_rate
            if time_s > MAX_TIME_S:
                raise InputError(
                    f"frame {record.key}: frame number / --frame-rate {frame_rate:g} is {time_s:g} s, past "
                    f"{MAX_TIME_S:g} s; give a higher --frame-rate"
                )
            record.time_s = time_s
            filled += 1
    return filled


def times_notice(where: str, filled: int, total: int, frame_rate: float) -> str:
    return (
        f"{where}: {filled} of {total} frames carry no time; time_s = frame number / {frame_rate:g} "
        "(--frame-rate to change)"
    )
