"""The model side of `predict`, shared by files and live streams: the options (`PredictConfig`), loading a
feature model and the object classes it was trained on, and `PredictSession`, which classifies records, smooths
each video's probabilities in its own state, links temporal context, and writes one `PredictionLine` per frame and
an `OnsetEvent` where a video's decision changes.

A video's state (its last frame, for context and windows; its smoothing; its onset state) belongs to one input: a
store, or a run of image/video inputs extracted together. A video of the same name in another input starts afresh.
Only the MAX_VIDEOS most recent videos keep a state, so a frame costs the same after any number of videos.
"""

from __future__ import annotations

import itertools
import os
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np
from pydantic import BaseModel

from handover_cli.config import PredictConfig, window_seconds
from handover_cli.console import Reporter
from handover_cli.errors import InputError
from handover_cli.io.store import dump_json, read_json, validate
from handover_cli.learning.detections import has_object
from handover_cli.learning.inputs import classifier_inputs
from handover_cli.learning.methods import IMAGE_METHODS, Predictor, load_predictor
from handover_cli.learning.temporal import OnsetDetector, Smoother, model_rule
from handover_cli.learning.timeline import fill_times
from handover_cli.learning.windows import evidence_weight, is_evidence, oldest_needed
from handover_cli.perception.profiles import recorded_profile
from handover_cli.schemas import FrameRecord, OnsetEvent, PredictionLine, RunConfig, StoreMeta, TrainConfig
from handover_cli.session.keep_events import EventKeeper

if TYPE_CHECKING:
    from handover_cli.session.output import Annotator


# Videos whose state is kept; past it the least recently seen is dropped. Inputs come video by video (a store
# in video order, a live source as one video), so a dropped video is one that is over.
MAX_VIDEOS = 256


@dataclass
class PredictSummary:
    frames: int = 0
    handover: int = 0
    not_classified: int = 0
    events: int = 0
    annotated: int = 0
    missing_images: list[str] = field(default_factory=list)
    untimed: int = 0  # frames that carried no time: frame / frame_rate


@dataclass
class _VideoState:
    smoother: Smoother
    detector: OnsetDetector
    last: FrameRecord | None = None  # its latest frame, which the next one follows


def load_model(run_dir: Path) -> tuple[Predictor, TrainedOn]:
    """The run folder's feature model and what it was trained on, its config.json read once and checked against
    it (one line where they disagree)."""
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
    run = run_config(run_dir)
    if run is None:
        return predictor, TrainedOn()
    trained = _trained_on(run_dir / "config.json", run)
    _check_agrees(run_dir / "config.json", run, predictor.config)
    return predictor, trained


def run_config(run_dir: Path) -> RunConfig | None:
    """The run's config.json, checked; None when the folder has none (made by hand). A damaged one is refused in
    one line: its object classes choose what extraction detects."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        return None
    try:
        data = read_json(path, "run config")
        if not isinstance(data, dict) or data.get("kind") != "run_config":
            raise InputError(f"{path}: not a run config")
        return validate(path, RunConfig, data)
    except InputError as err:
        raise InputError(f"{err}; {_RESTORE}") from err


@dataclass(frozen=True)
class TrainedOn:
    """What a model's run folder records of the detections it was trained on: their object classes, the
    perception profile (a run from before profiles: accurate's) and `--objects`/`--hands` of a realtime store
    (`profiles.recorded_setup`; {} for another profile's or a run from before they were recorded). Empty for a
    folder without config.json, or a model fitted in this process."""

    classes: list[str] = field(default_factory=list)
    profile: str | None = None
    setup: dict = field(default_factory=dict)


def _trained_on(path: Path, run: RunConfig) -> TrainedOn:
    """`TrainedOn` from the run config read from `path`; a damaged field refused in one line."""
    recorded = _recorded(path, run.meta.config)
    return TrainedOn(
        classes=list(recorded.get("object_classes", [])),
        profile=recorded_profile(recorded, recorded.get("perception_models", [])),
        setup={name: recorded[name] for name in ("objects", "hands") if name in recorded},
    )


def _names(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(name, str) and name for name in value)


def _name_or_none(value: Any) -> bool:
    return value is None or (isinstance(value, str) and bool(value))


# What `_trained_on` reads of config.json's meta.config (free-form, and a hand-edited file may hold anything there):
# each field's check and what it must be.
_RECORDED: dict[str, tuple[Callable[[Any], bool], str]] = {
    "object_classes": (_names, "a list of class names"),
    "perception_models": (_names, "a list of model names"),
    "profile": (_name_or_none, "a profile name"),
    "objects": (_name_or_none, "an object source's name"),
    "hands": (lambda value: isinstance(value, bool), "true or false"),
}


def _recorded(path: Path, config: dict) -> dict:
    """`config` (meta.config), each field `_trained_on` reads refused in one line when it is not what train wrote."""
    for name, (valid, what) in _RECORDED.items():
        if name in config and not valid(config[name]):
            raise InputError(f"{path}: meta.config.{name} is not {what}; {_RESTORE}")
    return config


_RESTORE = "restore the config.json `handover train` wrote beside this model.pt, or train again"


def _check_agrees(path: Path, run: RunConfig, checkpoint: TrainConfig) -> None:
    """config.json's settings are the checkpoint's: those asked (`train`, but `auto`, asked to be chosen) and the
    window and rule chosen (`decided`; a run from before it recorded them has only model.pt's)."""
    trained = checkpoint.model_dump()
    asked = {name: value for name, value in run.train.model_dump().items() if value != "auto"}
    chosen = {} if run.decided is None else run.decided.model_dump()
    for section, values in (("train", asked), ("decided", chosen)):
        for name, value in values.items():
            if value != trained[name]:
                raise InputError(
                    f"{path}: {section}.{name} is {value!r} but model.pt was trained with {trained[name]!r}; {_RESTORE}"
                )


def warn_other_profile(profile: str, trained: str | None, store: Path | None, reporter: Reporter) -> None:
    """One line when detections of one profile meet a model trained on another's (other models, other scores):
    those `store` holds, or (None) those this run extracts."""
    if trained is not None and profile != trained:
        holds, remedy = (f"{store} holds", "extract it") if store is not None else ("this run extracts", "predict")
        reporter.notice(
            f"warning: the model was trained on --profile {trained} detections and {holds} --profile {profile} "
            f"ones; predictions may be unreliable ({remedy} with --profile {trained}, or train on a store "
            f"extracted with --profile {profile})"
        )


def warn_other_setup(setup: dict, trained: dict, store: Path | None, reporter: Reporter) -> None:
    """One line per realtime setting (`--objects`, `--hands`) the detections were made with (`setup`: those `store`
    holds, or (None) those this run extracts) that is not the one the model was trained on: the columns are the
    same, their values not (another object's box, hands never found), so it warns rather than refuses."""
    holds = f"{store} holds ones made" if store is not None else "this run extracts"
    for name, value in setup.items():
        if name in trained and trained[name] != value:
            was, now = (_setting(name, v) for v in (trained[name], value))
            reporter.notice(
                f"warning: the model was trained on detections made {was} and {holds} {now}; predictions may be "
                f"unreliable (extract {was}, or train on a store extracted {now})"
            )


def _setting(name: str, value) -> str:
    return f"with --objects {value}" if name == "objects" else ("with" if value else "without") + " --hands"


def check_object_classes(classes: Sequence[str], trained: Sequence[str], where: str, reporter: Reporter) -> None:
    if trained and classes and sorted(trained) != sorted(classes):
        reporter.notice(
            f"warning: {where} has object classes {', '.join(classes)} but the model was trained on "
            f"{', '.join(trained)}; predictions may be unreliable"
        )


class PredictSession:
    """Classifies records, smooths per video, writes lines and events, and annotates."""

    def __init__(
        self,
        predictor: Predictor,
        config: PredictConfig,
        out: TextIO | None,
        annotator: Annotator | None,
        emit: Callable[[BaseModel], None] | None = None,
        trained: TrainedOn | None = None,
    ):
        """Lines go to `out` as JSON text (stdout, -o FILE) and, as their models, to `emit` where given. `trained`:
        what `load_model` read of the model's run folder (none for a model fitted in this process)."""
        self.predictor = predictor
        self.trained = trained if trained is not None else TrainedOn()
        self.given_smoothing = config.smoothing is not None
        rule = config.smoothing if config.smoothing is not None else model_rule(predictor.config)
        self.smoothing = rule.model_copy(update={"threshold": predictor.config.threshold})
        self.window = getattr(predictor.config, "window", 1)
        self.ramps = window_seconds(self.window) is not None
        self.frame_rate = config.frame_rate
        self.features = config.features
        self.events = config.events
        self.out, self.emit = out, emit
        self.annotator = annotator
        self.keeper = EventKeeper(config.keep_events) if config.keep_events is not None else None
        self.base = (config.output.parent if config.output is not None else Path(".")).resolve()
        self.summary = PredictSummary()
        self._videos: OrderedDict[tuple[int, str], _VideoState] = OrderedDict()
        self._input = 0

    @property
    def wants_images(self) -> bool:
        """Whether each record's image is needed: to annotate, or to keep with a clip."""
        return self.annotator is not None or self.keeper is not None

    def next_input(self, source: str = "", meta: StoreMeta | None = None) -> None:
        """The records that follow come from another input (`source`, its detections described by `meta`): its
        videos start afresh, whatever their names."""
        self._input += 1
        if self.keeper is not None:
            self.keeper.next_input(source, meta)

    def emit_events(self, from_video: bool) -> bool:
        if self.events is not None:
            return self.events
        return from_video or (self.given_smoothing and self.smoothing.method != "none")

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
        self.summary.untimed += fill_times(ok, self.frame_rate)
        self._link(ok)
        probabilities = iter(self._probabilities(ok))
        values = iter(self._feature_rows(ok))
        self._trim(ok)
        events = self.emit_events(from_video)
        images = itertools.repeat(None, len(records)) if images is None else images
        for record, image, file in zip(records, images, files, strict=True):
            probability, features = (next(probabilities), next(values)) if record.ok else (None, {})
            line, event = self.decide(record, file, probability, features, events, image)
            self.write(line)
            decision = line.decision
            self._count(decision)
            if event is not None:
                self.write(event)
                self.summary.events += 1
            if self.annotator is not None and image is not None:
                if from_video:
                    self.annotator.video_frame(record, image, probability, decision)
                else:
                    self.annotator.image(record, image, probability, decision)

    def classify_next(
        self, record: FrameRecord, events: bool, image: np.ndarray | None = None
    ) -> tuple[PredictionLine, OnsetEvent | None]:
        """One frame of a stream, frames arriving in order (`image`, its RGB pixels, for a kept clip)."""
        if not record.ok:
            return self.decide(record, None, None, {}, events, image)
        self.summary.untimed += fill_times([record], self.frame_rate)
        self._link([record])
        (probability,) = self._probabilities([record])
        (features,) = self._feature_rows([record])
        self._trim([record])
        return self.decide(record, None, probability, features, events, image)

    def _video(self, record: FrameRecord) -> _VideoState:
        """The state of the record's video in the current input (made on its first frame), now the most recent."""
        key = (self._input, record.video_name)
        state = self._videos.get(key)
        if state is None:
            smoother = Smoother(self.smoothing, self.ramps)
            state = self._videos[key] = _VideoState(smoother, OnsetDetector(record.video_name))
            while len(self._videos) > MAX_VIDEOS:
                self._videos.popitem(last=False)
        else:
            self._videos.move_to_end(key)
        return state

    def _link(self, records: Sequence[FrameRecord]) -> None:
        """Temporal context: each record (in frame order per video) follows the previous frame of its video,
        also one given in an earlier call (a video or a stream is classified a frame at a time)."""
        for record in records:
            state = self._video(record)
            record.previous, state.last = state.last, record

    def _trim(self, records: Sequence[FrameRecord]) -> None:
        """Keep only as many previous frames as the model looks back (its context, over its window) behind the
        latest frame of each video in `records`, so a long run holds no chain and a frame walks only its own."""
        config = self.predictor.config
        for record in {record.video_name: record for record in records}.values():
            oldest_needed(record, config).previous = None

    def decide(
        self,
        record: FrameRecord,
        file: str | None,
        probability: float | None,
        features: dict[str, float],
        events: bool,
        image: np.ndarray | None = None,
    ) -> tuple[PredictionLine, OnsetEvent | None]:
        """A classified record's line (smoothed in its video's state) and the onset event it causes, if any (None
        without `events`; a kept clip's events are found either way, `image` kept with its frame)."""
        smoothed = decision = None
        if record.ok:
            no_object_rule = getattr(self.predictor.config, "no_object_rule", True)
            evidence = is_evidence(record, no_object_rule)
            weight = evidence_weight(record, self.window, no_object_rule)
            smoothed, decision = self._video(record).smoother.update(probability, record.time_s, evidence, weight)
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
        if decision is not None and (events or self.keeper is not None):
            found = self._video(record).detector.update(decision, record.frame, record.time_s)
            event = OnsetEvent(**found) if found is not None else None
        if self.keeper is not None:
            self.keeper.add(record, image, event)
        return line, event if events else None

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

    def _count(self, decision: int | None) -> None:
        self.summary.frames += 1
        if decision is None:
            self.summary.not_classified += 1
        else:
            self.summary.handover += decision

    def write(self, line: BaseModel) -> None:
        """One line out: a `PredictionLine` or `OnsetEvent` (live's with their timing)."""
        if self.out is not None:
            self.out.write(dump_json(line, indent=None))
        if self.emit is not None:
            self.emit(line)

    def relative(self, path: Path | None) -> str | None:
        return None if path is None else os.path.relpath(Path(path).resolve(), self.base)
