"""`handover predict --camera N | --source URL`: the live loop with bounded latency.

The reader thread (`sources.Reader`) keeps the newest frame; the loop takes it when it is free, skips it when
it is older than `--max-latency`, runs perception and the model on it, smooths, and writes one JSON line per
frame (a `LivePredictionLine`, flushed) and the `handover_start` / `handover_end` events (`LiveOnsetEvent`).
Each line carries the frame's capture time, decision time and latency. Source faults end the run in one line
with the output complete up to the last frame; Ctrl-C, or SIGTERM (how systemd and docker stop a service), ends it
with a one-line summary.
"""

from __future__ import annotations

import collections
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel

from handover_cli.config import LiveOptions
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, first_line, flag_of
from handover_cli.render.drawing import annotate_frame, draw_status
from handover_cli.schemas import FrameRecord, LiveOnsetEvent, LivePredictionLine
from handover_cli.session.classify import (
    PredictConfig,
    PredictSession,
    load_model,
)
from handover_cli.session.extract_options import perception_config, warn_perception
from handover_cli.session.output import ReaderGone, output_stream
from handover_cli.stages.live.preview import Preview
from handover_cli.stages.live.sources import (
    Captured,
    Ended,
    Latest,
    Reader,
    Source,
    SourceFault,
    Stalled,
    open_camera,
    open_stream,
)
from handover_cli.stages.live.stops import SigtermStops, Terminated, sigterm_stops

# Latency percentiles are over the most recent frames, so a run of days holds bounded memory.
LATENCY_WINDOW = 100_000
# The preview's fps is over the last this many processed frames.
FPS_WINDOW = 30

Perceive = Callable[[FrameRecord, np.ndarray], FrameRecord]


# OpenCV takes a camera index as a C int.
MAX_CAMERA = 2**31 - 1

LIVE_SOURCES = ("camera", "source")
# the rest of LiveOptions: how a live source runs, nothing without one
LIVE_ONLY = tuple(name for name in LiveOptions.model_fields if name not in LIVE_SOURCES)


def check_live_options(given: set[str]) -> bool:
    """Whether the run is live (`given`: the options on the command line); one line for a live-only option
    without a live source, or both sources."""
    sources = [name for name in LIVE_SOURCES if name in given]
    if len(sources) == 2:
        raise InputError("--camera and --source: give one live source, not both")
    stray = next((name for name in LIVE_ONLY if name in given), None)
    if not sources and stray is not None:
        raise InputError(f"{flag_of(stray)}: only for live input; add --camera N or --source URL")
    return bool(sources)


def source_opener(camera: int | None, url: str | None, realtime: bool, annotate: Path | None) -> Callable[[], Source]:
    """What opens the live source, once the options are checked (one line each)."""
    if annotate is not None:
        raise InputError("--annotate: not for live input; watch a live run with --preview PORT")
    if camera is not None:
        if not 0 <= camera <= MAX_CAMERA:
            raise InputError(f"--camera {camera}: must be a camera index, 0 to {MAX_CAMERA}")
        if realtime:
            raise InputError("--realtime: plays a --source video file at its own rate; a camera is live already")
        return lambda: open_camera(camera)
    if "://" in url:
        if realtime:
            raise InputError("--realtime: plays a --source video file at its own rate; a stream is live already")
    elif not Path(url).is_file():  # before the models load: a stream is reached only when the run starts
        problem = "is a folder" if Path(url).is_dir() else "no such video file"
        raise SourceFault(f"--source {url}: {problem}; give a video file or a stream URL")
    return lambda: open_stream(url, realtime)


@dataclass
class LiveSummary:
    processed: int = 0
    dropped: int = 0  # replaced by a newer frame before the pipeline was free
    skipped: int = 0  # older than --max-latency when their turn came
    events: int = 0
    interrupted: bool = False
    stopped_by: str = "Ctrl-C"  # or SIGTERM
    latency_total: float = 0.0
    latencies: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=LATENCY_WINDOW))
    decided: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=FPS_WINDOW))

    def stop(self, by: KeyboardInterrupt) -> LiveSummary:
        self.interrupted, self.stopped_by = True, "SIGTERM" if isinstance(by, Terminated) else "Ctrl-C"
        return self

    def add(self, latency: float, decided_mono: float) -> None:
        self.processed += 1
        self.latency_total += latency
        self.latencies.append(latency)
        self.decided.append(decided_mono)

    @property
    def mean_latency(self) -> float:
        return self.latency_total / self.processed if self.processed else 0.0

    @property
    def p95_latency(self) -> float:
        return float(np.percentile(self.latencies, 95)) if self.latencies else 0.0

    @property
    def fps(self) -> float:
        span = self.decided[-1] - self.decided[0] if len(self.decided) > 1 else 0.0
        return (len(self.decided) - 1) / span if span > 0 else 0.0

    def line(self) -> str:
        how = f"stopped ({self.stopped_by})" if self.interrupted else "source ended"
        return (
            f"{how}: {self.processed} frames processed, {self.dropped} dropped, {self.skipped} skipped "
            f"(older than --max-latency), {self.events} events; "
            f"latency mean {self.mean_latency:.3f} s, p95 {self.p95_latency:.3f} s"
        )


def _fault(source: Source, ended: Ended, frames: int) -> SourceFault:
    if isinstance(ended.error, SourceFault):  # the source's own words (a truncated file)
        return ended.error
    if ended.error is not None:
        why = first_line(ended.error)
        return SourceFault(f"{source.label}: failed after {frames} frames ({why}); check the camera or stream")
    if source.kind == "camera":
        return SourceFault(
            f"{source.label}: the camera stopped delivering frames after {frames} (unplugged?); reconnect it"
        )
    return SourceFault(f"{source.label}: the stream ended after {frames} frames; check the sender and run again")


def run_live(
    source: Source,
    session: PredictSession,
    perceive: Perceive,
    options: LiveOptions,
    *,
    preview: Preview | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> LiveSummary:
    """Process `source` until it ends (a file: the normal end), fails (SourceFault) or Ctrl-C; lines go to
    `session.write`. `clock`: the monotonic clock that stamps frames and measures latencies."""
    latest = Latest(lossless=not source.paced)
    reader = Reader(source, latest, clock).start()
    summary = LiveSummary()
    events = session.emit_events(from_video=True)
    session.next_input(source.label)
    try:
        while True:
            try:
                frame = latest.take(options.stall_timeout)
            except Stalled:
                raise SourceFault(
                    f"{source.label}: no frame for {options.stall_timeout:g} s (--stall-timeout); "
                    "check the camera or stream, or raise --stall-timeout"
                ) from None
            except Ended as ended:
                if ended.error is None and source.kind == "file":
                    break
                raise _fault(source, ended, reader.read) from None
            if options.max_latency is not None and clock() - frame.mono > options.max_latency:
                summary.skipped += 1
                continue
            _step(frame, source, session, perceive, options, events, summary, preview, latest, clock)
    except KeyboardInterrupt as stop:
        summary.stop(stop)
    finally:
        # a read still blocked (a stalled stream) keeps its capture: releasing it under the read is unsafe
        if reader.stop():
            source.close()
        if session.keeper is not None:
            session.keeper.close()
        summary.dropped = latest.dropped
    return summary


def _step(
    frame: Captured,
    source: Source,
    session: PredictSession,
    perceive: Perceive,
    options: LiveOptions,
    events: bool,
    summary: LiveSummary,
    preview: Preview | None,
    latest: Latest,
    clock: Callable[[], float],
) -> None:
    height, width = frame.image.shape[:2]
    record = FrameRecord(
        video_name=source.name, frame=frame.index, time_s=round(frame.time_s, 3), width=width, height=height
    )
    rgb = cv2.cvtColor(frame.image, cv2.COLOR_BGR2RGB)
    record = perceive(record, rgb)
    line, event = session.classify_next(record, events, rgb)
    decided = clock()
    latency = max(0.0, decided - frame.mono)
    # decided_at from the monotonic latency: a wall-clock step (NTP) cannot make a latency negative
    timing = {
        "captured_at": round(frame.wall, 6),
        "decided_at": round(frame.wall + latency, 6),
        "latency_s": round(latency, 6),
    }
    if not options.events_only:
        session.write(LivePredictionLine(**line.model_dump(), **timing))
    if event is not None:
        session.write(LiveOnsetEvent(**event.model_dump(), **timing))
        summary.events += 1
    summary.add(latency, decided)
    if preview is not None:
        drawn = annotate_frame(rgb, record, line.probability, line.decision)
        status = f"{summary.fps:.1f} fps   latency {latency:.2f} s   dropped {latest.dropped}"
        preview.show(draw_status(drawn, status))


def live_predict(
    open_source: Callable[[], Source],
    config: PredictConfig,
    options: LiveOptions,
    *,
    modules: dict | None = None,
    reporter: Reporter = QUIET,
    emit: Callable[[BaseModel], None] | None = None,
) -> LiveSummary:
    """Load the model and the perception modules, open the source, and run until it ends, fails, Ctrl-C or SIGTERM.
    A fault (SourceFault) is raised after `-o` FILE is written complete up to the last frame. `emit`: handed each
    line's model, in place of stdout (the Python API's iterator)."""
    with sigterm_stops() as stops:
        return _live_predict(open_source, config, options, modules, reporter, stops, emit)


def _live_predict(
    open_source: Callable[[], Source],
    config: PredictConfig,
    options: LiveOptions,
    modules: dict | None,
    reporter: Reporter,
    stops: SigtermStops,
    emit: Callable[[BaseModel], None] | None,
) -> LiveSummary:
    try:  # loading takes seconds: a stop meanwhile ends the run as one during it would
        stops.arm()
        from handover_cli.perception.loop import detect_frame, load_modules

        predictor, trained = load_model(config.model)
        extract = perception_config(config, trained)
        warn_perception(extract, trained, reporter)
        modules = load_modules(extract, modules=modules, reporter=reporter)
    except KeyboardInterrupt as stop:
        summary = LiveSummary().stop(stop)
        reporter.notice(summary.line())
        return summary
    preview = Preview(options.preview).start() if options.preview is not None else None
    if preview is not None:
        reporter.notice(f"preview: {preview.url}")
    fault: SourceFault | None = None
    try:
        with output_stream(config.output, stdout=emit is None) as lines:
            session = PredictSession(predictor, config, lines, None, emit, trained)
            source = open_source()  # a missing camera leaves no -o file: the error leaves the block
            try:
                perceive = functools.partial(detect_frame, modules=modules)
                summary = run_live(source, session, perceive, options, preview=preview)
            except SourceFault as err:  # the lines so far are kept: leave the block normally, raise after
                fault = err
            except ReaderGone:
                reporter.notice("stdout was closed by its reader; stopped")
                return LiveSummary()
            finally:
                stops.disarm()  # from here on the output is being finished
    finally:
        if preview is not None:
            preview.close()
    if fault is not None:
        raise fault
    reporter.notice(summary.line())
    return summary
