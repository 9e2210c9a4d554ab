"""`handover predict`: classify images, folders, videos or feature stores with a trained model.

One JSON line per frame (a `PredictionLine`) goes to stdout or `-o FILE`, in input order; a video's (or a
store's) frames are classified in frame order, each video with its own smoothing state, and an `OnsetEvent`
line follows the frame where a video's decision changes. Progress and notices go to stderr only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TextIO

import cv2
import numpy as np

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.io.frames import IMAGE_EXTENSIONS as IMAGE_SUFFIXES
from handover_cli.io.store import atomic_open, dump_json, ensure_dir, read_json, sha256_bytes
from handover_cli.io.video import VIDEO_EXTENSIONS as VIDEO_SUFFIXES
from handover_cli.learning.features import has_object
from handover_cli.learning.inputs import classifier_inputs
from handover_cli.learning.methods import IMAGE_METHODS, Predictor, load_predictor
from handover_cli.learning.temporal import OnsetDetector, Smoother, SmoothingConfig
from handover_cli.perception.objects import resolve_classes
from handover_cli.render.drawing import annotate_frame
from handover_cli.schemas import FrameRecord, OnsetEvent, PredictionLine, load_feature_store
from handover_cli.vocab import COCO_CATEGORIES

if TYPE_CHECKING:
    from handover_cli.stages.extract import ExtractConfig

InputKind = Literal["store", "image", "folder", "video"]
# Frames per second of an annotated video whose frames carry no timestamps.
FALLBACK_FPS = 10.0


@dataclass(frozen=True)
class PredictConfig:
    """Everything `predict` needs besides its inputs. `smoothing.threshold` is replaced by the model's.
    `events=None` means: on for video inputs and whenever smoothing is set."""

    model: Path
    output: Path | None = None
    annotate: Path | None = None
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    events: bool | None = None
    features: bool = True
    extract: ExtractConfig | None = None


@dataclass
class PredictSummary:
    frames: int = 0
    handover: int = 0
    not_classified: int = 0
    events: int = 0
    annotated: int = 0
    missing_images: list[str] = field(default_factory=list)


def input_kind(path: Path) -> InputKind:
    """What an INPUT is, or one line saying why it cannot be used."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        if not any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.rglob("*") if p.is_file()):
            raise InputError(f"{path}: folder holds no images; give a folder of frames (.jpg, .png, ...)")
        return "folder"
    suffix = path.suffix.lower()
    if suffix == ".json":
        return "store"
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    raise InputError(
        f"{path}: unsupported file type {suffix or '(no suffix)'!r}; give an image (.jpg, .png, ...), "
        "a video (.mp4, .avi, ...), a folder of images or a feature store (.json)"
    )


def load_model(run_dir: Path) -> Predictor:
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"{run_dir}: no such model folder; give the folder `handover train -o` wrote")
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: is a file, not a run folder; give the folder `handover train -o` wrote")
    predictor = load_predictor(run_dir)
    if predictor.config.method in IMAGE_METHODS:
        raise InputError(
            f"{run_dir}: method {predictor.config.method} classifies pixels, not features; "
            "`handover predict` takes feature models (--method mlp)"
        )
    return predictor


def trained_object_classes(run_dir: Path) -> list[str]:
    """The object classes a model was trained on, as its run's config.json records them; [] when it cannot tell."""
    path = Path(run_dir) / "config.json"
    try:
        config = read_json(path, "run config") if path.is_file() else {}
    except InputError:
        return []
    recorded = config.get("meta", {}).get("config", {}) if isinstance(config, dict) else {}
    return list(recorded.get("object_classes") or [])


def check_object_classes(classes: Sequence[str], trained: Sequence[str], where: str, reporter: Reporter) -> None:
    if trained and classes and sorted(trained) != sorted(classes):
        reporter.notice(
            f"warning: {where} has object classes {', '.join(classes)} but the model was trained on "
            f"{', '.join(trained)}; predictions may be unreliable"
        )


@contextmanager
def output_stream(path: Path | None) -> Iterator[TextIO]:
    """stdout (each line flushed, for a consumer reading live), or FILE written to a temporary file in the
    same folder and renamed on success: FILE is never left half-written."""
    if path is None:
        yield _Flushing(sys.stdout)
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


class PredictSession:
    """Classifies records, smooths per video, writes lines and events, and annotates."""

    def __init__(self, predictor: Predictor, config: PredictConfig, out: TextIO, annotator: Annotator | None):
        self.predictor = predictor
        self.trained_classes = trained_object_classes(config.model)
        self.smoothing = config.smoothing.model_copy(update={"threshold": predictor.config.threshold})
        self.features = config.features
        self.events = config.events
        self.out = out
        self.annotator = annotator
        self.base = (config.output.parent if config.output is not None else Path(".")).resolve()
        self.summary = PredictSummary()
        self._smoothers: dict[str, Smoother] = {}
        self._detectors: dict[str, OnsetDetector] = {}
        self._last: dict[str, FrameRecord] = {}

    def emit_events(self, from_video: bool) -> bool:
        return self.events if self.events is not None else from_video or self.smoothing.method != "none"

    def run(
        self,
        records: Sequence[FrameRecord],
        images: Iterable[np.ndarray | None] | None,
        files: Sequence[str | None],
        from_video: bool,
    ) -> None:
        """`records` in the order to write them (each video in frame order); `images` one RGB image (or None)
        per record to annotate, None for no annotation; `files` each record's image path relative to `self.base`."""
        ok = [record for record in records if record.ok]
        self._link(ok)
        probabilities = iter(self._probabilities(ok))
        values = iter(self._feature_rows(ok))
        self._trim()
        events = self.emit_events(from_video)
        images = itertools.repeat(None, len(records)) if images is None else images
        for record, image, file in zip(records, images, files, strict=True):
            probability, features = (next(probabilities), next(values)) if record.ok else (None, {})
            line, event = self.decide(record, file, probability, features, events)
            self._write(line)
            decision = line.decision
            self._count(decision)
            if event is not None:
                self._write(event)
                self.summary.events += 1
            if self.annotator is not None and image is not None:
                if from_video:
                    self.annotator.video_frame(record, image, probability, decision)
                else:
                    self.annotator.image(record, image, probability, decision)

    def classify_next(self, record: FrameRecord, events: bool) -> tuple[PredictionLine, OnsetEvent | None]:
        """One frame of a stream, frames arriving in order."""
        if not record.ok:
            return self.decide(record, None, None, {}, events)
        self._link([record])
        (probability,) = self._probabilities([record])
        (features,) = self._feature_rows([record])
        self._trim()
        return self.decide(record, None, probability, features, events)

    def _link(self, records: Sequence[FrameRecord]) -> None:
        """Temporal context: each record (in frame order per video) follows the previous frame of its video,
        also one given in an earlier call (a video or a stream is classified a frame at a time)."""
        for record in records:
            record.previous = self._last.get(record.video_name)
            self._last[record.video_name] = record

    def _trim(self) -> None:
        """Keep only as many previous frames as the model's context looks back, so a long run holds no chain."""
        for record in self._last.values():
            for _ in range(getattr(self.predictor.config, "context", 0)):
                if record.previous is None:
                    break
                record = record.previous
            record.previous = None

    def decide(
        self, record: FrameRecord, file: str | None, probability: float | None, features: dict[str, float], events: bool
    ) -> tuple[PredictionLine, OnsetEvent | None]:
        """A classified record's line (smoothed in its video's state) and the onset event it causes, if any."""
        smoothed = decision = None
        if record.ok:
            smoothed, decision = self._smoother(record.video_name).update(probability)
        line = PredictionLine(
            key=record.key,
            video_name=record.video_name,
            frame=record.frame,
            file=file,
            time_s=record.time_s,
            status=record.status,
            has_object=has_object(record) if record.ok else None,
            probability=probability,
            smoothed=smoothed,
            decision=decision,
            features=features,
        )
        event = None
        if decision is not None and events:
            found = self._detector(record.video_name).update(decision, record.frame, record.time_s)
            event = OnsetEvent(**found) if found is not None else None
        return line, event

    def _probabilities(self, records: Sequence[FrameRecord]) -> list[float]:
        scores = self.predictor.predict_proba(records) if records else np.zeros(0, dtype=np.float32)
        bad = np.flatnonzero(~np.isfinite(scores))
        if len(bad):  # never a NaN line, nor a NaN silently decided as 0
            key = records[bad[0]].key
            raise InputError(f"frame {key}: the model's probability is not finite; train the model again")
        return scores.tolist()

    def _feature_rows(self, records: Sequence[FrameRecord]) -> list[dict[str, float]]:
        if not self.features or not records:
            return [{} for _ in records]
        matrix, names = classifier_inputs(records, self.predictor.config)
        return [dict(zip(names, (round(float(v), 4) for v in row), strict=True)) for row in matrix]

    def _smoother(self, video: str) -> Smoother:
        return self._smoothers.setdefault(video, Smoother(self.smoothing))

    def _detector(self, video: str) -> OnsetDetector:
        return self._detectors.setdefault(video, OnsetDetector(video))

    def _count(self, decision: int | None) -> None:
        self.summary.frames += 1
        if decision is None:
            self.summary.not_classified += 1
        else:
            self.summary.handover += decision

    def _write(self, line: PredictionLine | OnsetEvent) -> None:
        self.out.write(dump_json(line, indent=None))

    def relative(self, path: Path | None) -> str | None:
        return None if path is None else os.path.relpath(Path(path).resolve(), self.base)


def in_video_order(records: Iterable[FrameRecord]) -> list[FrameRecord]:
    """Videos in order of first appearance, each video's frames by frame index."""
    videos: dict[str, list[FrameRecord]] = {}
    for record in records:
        videos.setdefault(record.video_name, []).append(record)
    return [record for frames in videos.values() for record in sorted(frames, key=lambda r: r.frame)]


def _predict_store(path: Path, session: PredictSession, reporter: Reporter) -> None:
    store = load_feature_store(path, notice=reporter.notice)
    check_object_classes(store.meta.object_classes, session.trained_classes, str(path), reporter)
    records = in_video_order(store.frames)
    sources = [path.parent / record.file if record.file else None for record in records]
    images = _store_images(records, sources, session.summary) if session.annotator is not None else None
    session.run(records, images, [session.relative(source) for source in sources], from_video=False)


def _store_images(
    records: Sequence[FrameRecord], sources: Sequence[Path | None], summary: PredictSummary
) -> Iterator[np.ndarray | None]:
    """Each record's image as RGB, read when its turn comes (a store may hold thousands); a missing or
    unreadable one is None and is listed in `summary.missing_images`. An image file whose hash is not the
    record's is refused: the store's detections would be drawn on another picture."""
    for record, source in zip(records, sources, strict=True):
        data = source.read_bytes() if source is not None and source.is_file() else b""
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        if image is not None and record.sha256 is not None and sha256_bytes(data) != record.sha256:
            raise InputError(
                f"{source}: is not the image of frame {record.key} in the store (its sha256 differs); "
                "restore the frames the store was extracted from, or re-extract it"
            )
        if image is None:
            summary.missing_images.append(str(source or f"{record.key} (no file in the store)"))
            yield None
        else:
            yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def perception_config(config: PredictConfig, trained: Sequence[str], reporter: Reporter) -> ExtractConfig:
    """The extraction options for pixels: the model's object classes (`trained`) unless --object-class was given."""
    from handover_cli.stages.extract import ExtractConfig

    extract = config.extract or ExtractConfig()
    if trained and "object_classes" not in extract.model_fields_set:
        extract = extract.model_copy(update={"object_classes": list(trained)})
    requested = resolve_classes(extract.object_classes, COCO_CATEGORIES)  # `any` -> the class names it stands for
    check_object_classes(requested, trained, "--object-class", reporter)
    return extract


def _predict_media(
    paths: Sequence[Path], session: PredictSession, config: PredictConfig, reporter: Reporter, modules: dict | None
) -> None:
    """One extraction run over consecutive image/folder/video inputs, so the models load once. A video's
    records have the video file as their `file`, which is how they are told from images."""
    from handover_cli.stages.extract import iter_extract

    extract = perception_config(config, session.trained_classes, reporter)
    annotate = session.annotator is not None
    frames = iter_extract(paths, extract, modules=modules, base_dir=session.base, reporter=reporter)
    for record, image in frames:
        from_video = record.file is not None and Path(record.file).suffix.lower() in VIDEO_SUFFIXES
        session.run([record], [image] if annotate else None, [record.file], from_video=from_video)


def predict(
    inputs: Sequence[Path],
    config: PredictConfig,
    *,
    modules: dict | None = None,
    reporter: Reporter = QUIET,
) -> PredictSummary:
    """Classify every frame of `inputs` (images, folders, videos, feature stores) in the order given."""
    if not inputs:
        raise InputError("no INPUT given; give images, folders, videos or feature stores")
    kinds = [(Path(path), input_kind(Path(path))) for path in inputs]
    config = dataclasses.replace(
        config,
        model=Path(config.model),
        output=None if config.output is None else Path(config.output),
        annotate=None if config.annotate is None else Path(config.annotate),
    )
    predictor = load_model(config.model)
    annotator = Annotator(config.annotate) if config.annotate is not None else None
    with output_stream(config.output) as out:
        session = PredictSession(predictor, config, out, annotator)
        try:
            for is_store, group in itertools.groupby(kinds, key=lambda item: item[1] == "store"):
                paths = [path for path, _kind in group]
                if is_store:
                    for path in paths:
                        _predict_store(path, session, reporter)
                else:
                    _predict_media(paths, session, config, reporter, modules)
        except ReaderGone:
            reporter.notice("stdout was closed by its reader; stopped")
        finally:
            if annotator is not None:
                annotator.close()
    summary = session.summary
    if annotator is not None:
        summary.annotated = annotator.written
        if summary.missing_images:
            reporter.notice(
                f"annotate: skipped {len(summary.missing_images)} frames whose images are missing "
                f"(first: {summary.missing_images[0]})"
            )
    reporter.notice(
        f"predicted {summary.frames} frames: {summary.handover} handover, "
        f"{summary.frames - summary.handover - summary.not_classified} not, {summary.not_classified} not classified"
        + (f"; {summary.events} onset events" if summary.events else "")
        + (f"; {summary.annotated} annotated in {config.annotate}" if annotator is not None else "")
    )
    return summary
