"""`handover predict`: classify images, folders, videos or feature stores with a trained model.

One JSON line per frame (a `PredictionLine`) goes to stdout or `-o FILE`, in input order; a video's (or a
store's) frames are classified in frame order, each video of each input with its own state (context, window,
smoothing), and an `OnsetEvent` line follows the frame where a video's decision changes. Progress and notices go
to stderr only. This module turns the inputs into records; `session.classify` classifies them and `session.output`
writes the results.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel

from handover_cli.config import ExtractConfig
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.io.images import IMAGE_EXTENSIONS as IMAGE_SUFFIXES
from handover_cli.io.store import sha256_bytes
from handover_cli.io.video import VIDEO_EXTENSIONS as VIDEO_SUFFIXES
from handover_cli.labels.book import open_store
from handover_cli.learning.features import check_fields
from handover_cli.learning.timeline import check_frame_rate, times_notice
from handover_cli.perception.profiles import recorded_profile, recorded_setup
from handover_cli.schemas import FrameRecord
from handover_cli.session.classify import (
    PredictConfig,
    PredictSession,
    PredictSummary,
    check_object_classes,
    load_model,
    warn_other_profile,
    warn_other_setup,
)
from handover_cli.session.extract_options import perception_config, warn_perception
from handover_cli.session.output import Annotator, ReaderGone, output_stream

InputKind = Literal["store", "image", "folder", "video"]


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


def in_video_order(records: Iterable[FrameRecord]) -> list[FrameRecord]:
    """Videos in order of first appearance, each video's frames by frame index."""
    videos: dict[str, list[FrameRecord]] = {}
    for record in records:
        videos.setdefault(record.video_name, []).append(record)
    return [record for frames in videos.values() for record in sorted(frames, key=lambda r: r.frame)]


def _predict_store(path: Path, session: PredictSession, reporter: Reporter) -> None:
    store = open_store(path, notice=reporter.notice)
    session.next_input(str(path), store.meta)
    check_object_classes(store.meta.object_classes, session.trained.classes, str(path), reporter)
    profile = recorded_profile(store.meta.config, [m.name for m in store.meta.models])
    warn_other_profile(profile, session.trained.profile, path, reporter)
    warn_other_setup(recorded_setup(profile, store.meta.config), session.trained.setup, path, reporter)
    check_fields(session.predictor.config.representation, store.frames, str(path))
    records = in_video_order(store.frames)
    sources = [path.parent / record.file if record.file else None for record in records]
    images = _store_images(records, sources, session.summary) if session.wants_images else None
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


def _predict_media(
    paths: Sequence[Path], session: PredictSession, extract: ExtractConfig, reporter: Reporter, modules: dict | None
) -> None:
    """One extraction run over consecutive image/folder/video inputs, so the models load once. A video's
    records have the video file as their `file`, which is how they are told from images."""
    from handover_cli.perception.loop import iter_extract

    warn_perception(extract, session.trained, reporter)
    annotate = session.wants_images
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
    emit: Callable[[BaseModel], None] | None = None,
) -> PredictSummary:
    """Classify every frame of `inputs` (images, folders, videos, feature stores) in the order given. `emit`: handed
    each line's model, in place of stdout (the Python API; -o FILE is written either way)."""
    if not inputs:
        raise InputError("no INPUT given; give images, folders, videos or feature stores")
    check_frame_rate(config.frame_rate)
    kinds = [(Path(path), input_kind(Path(path))) for path in inputs]
    predictor, trained = load_model(config.model)
    extract = perception_config(config, trained)  # its options checked before any input is read
    annotator = Annotator(config.annotate) if config.annotate is not None else None
    with output_stream(config.output, stdout=emit is None) as out:
        session = PredictSession(predictor, config, out, annotator, emit, trained)
        try:
            for is_store, group in itertools.groupby(kinds, key=lambda item: item[1] == "store"):
                paths = [path for path, _kind in group]
                if is_store:
                    for path in paths:
                        _predict_store(path, session, reporter)
                else:
                    # one extraction run: its video names are unique (frames.plan_frames)
                    session.next_input(", ".join(str(path) for path in paths))
                    _predict_media(paths, session, extract, reporter, modules)
        except ReaderGone:
            reporter.notice("stdout was closed by its reader; stopped")
        finally:
            if annotator is not None:
                annotator.close()
            if session.keeper is not None:
                session.keeper.close()
    summary = session.summary
    if annotator is not None:
        summary.annotated = annotator.written
        if summary.missing_images:
            reporter.notice(
                f"annotate: skipped {len(summary.missing_images)} frames whose images are missing "
                f"(first: {summary.missing_images[0]})"
            )
    if summary.untimed:
        reporter.notice(times_notice("predict", summary.untimed, summary.frames, config.frame_rate))
    reporter.notice(
        f"predicted {summary.frames} frames: {summary.handover} handover, "
        f"{summary.frames - summary.handover - summary.not_classified} not, {summary.not_classified} not classified"
        + (f"; {summary.events} onset events" if summary.events else "")
        + (f"; {summary.annotated} annotated in {config.annotate}" if annotator is not None else "")
        + (f"; {len(session.keeper.written)} clips kept in {config.keep_events}" if session.keeper is not None else "")
    )
    return summary
