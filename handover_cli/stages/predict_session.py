"""The model side of `predict`, shared by files and live streams: the options (`PredictConfig`), loading a
feature model and the object classes it was trained on, and `PredictSession`, which classifies records, smooths
each video's probabilities in its own state, links temporal context, and writes one `PredictionLine` per frame and
an `OnsetEvent` where a video's decision changes.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from handover_cli.console import Reporter
from handover_cli.errors import InputError
from handover_cli.io.store import dump_json, read_json
from handover_cli.learning.detections import has_object
from handover_cli.learning.inputs import classifier_inputs
from handover_cli.learning.methods import IMAGE_METHODS, Predictor, load_predictor
from handover_cli.learning.temporal import OnsetDetector, Smoother, SmoothingConfig
from handover_cli.perception.profiles import recorded_profile
from handover_cli.schemas import FrameRecord, OnsetEvent, PredictionLine

if TYPE_CHECKING:
    from handover_cli.stages.extract_config import ExtractConfig
    from handover_cli.stages.predict_output import Annotator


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


def _run_record(run_dir: Path) -> dict | None:
    """What a run's config.json records of the store it was trained on; None when it cannot tell."""
    path = Path(run_dir) / "config.json"
    try:
        config = read_json(path, "run config") if path.is_file() else None
    except InputError:
        return None
    recorded = config.get("meta", {}).get("config") if isinstance(config, dict) else None
    return recorded if isinstance(recorded, dict) else None


def trained_object_classes(run_dir: Path) -> list[str]:
    """The object classes a model was trained on, as its run's config.json records them; [] when it cannot tell."""
    return list((_run_record(run_dir) or {}).get("object_classes") or [])


def trained_profile(run_dir: Path) -> str | None:
    """The perception profile whose detections a model was trained on (a run from before profiles: accurate's);
    None when it cannot tell."""
    recorded = _run_record(run_dir)
    return None if recorded is None else recorded_profile(recorded)


def check_profile(profile: str, trained: str | None, where: str, reporter: Reporter) -> None:
    """One line when detections of one profile meet a model trained on another's (other models, other scores)."""
    if trained is not None and profile != trained:
        reporter.notice(
            f"warning: {where} has detections of --profile {profile} but the model was trained on --profile "
            f"{trained} detections; predictions may be unreliable (extract the training store with --profile "
            f"{profile} and train again)"
        )


def check_object_classes(classes: Sequence[str], trained: Sequence[str], where: str, reporter: Reporter) -> None:
    if trained and classes and sorted(trained) != sorted(classes):
        reporter.notice(
            f"warning: {where} has object classes {', '.join(classes)} but the model was trained on "
            f"{', '.join(trained)}; predictions may be unreliable"
        )


class PredictSession:
    """Classifies records, smooths per video, writes lines and events, and annotates."""

    def __init__(self, predictor: Predictor, config: PredictConfig, out: TextIO, annotator: Annotator | None):
        self.predictor = predictor
        self.trained_classes = trained_object_classes(config.model)
        self.trained_profile = trained_profile(config.model)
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
        """Keep only as many previous frames as the model looks back (its context, over its window), so a long
        run holds no chain."""
        config = self.predictor.config
        for record in self._last.values():
            for _ in range(getattr(config, "context", 0) + getattr(config, "window", 1) - 1):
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
