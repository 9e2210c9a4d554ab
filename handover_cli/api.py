"""The Python API: one function per command, for notebooks and scripts (`from handover_cli import api`).

Each function takes the command's inputs and outputs as arguments and its settings as keyword arguments named as
the command's options are (`--object-score` -> `object_score`), validated by the config model the command builds
(`ExtractConfig`, `TrainConfig`, `SmoothingConfig`, `LiveOptions`), so a setting left out has the command's
default; then it calls the stage function the command calls and returns the artifact's model. `progress=False`
silences the progress bars and notices the command prints on stderr. Errors are the command's one-line
`HandoverError`s (`ConfigError` naming the field).

    store = api.read_store("feats.json")
    metrics = api.train("feats.json", "runs/mine", method="hgb")
    lines = api.predict(["clip.mp4"], "runs/mine", smoothing={"method": "hysteresis"})
    for line in api.live("runs/mine", camera=0): ...
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import json
import queue
import tempfile
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from handover_cli.config import LiveOptions, SmoothingConfig, build
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.schemas import (
    FeatureStore,
    LiveOnsetEvent,
    LivePredictionLine,
    Metrics,
    OnsetEvent,
    PredictionLine,
    TrainMetrics,
)

if TYPE_CHECKING:  # the stages load torch: imported when called
    from handover_cli.stages.extract import ExtractSummary
    from handover_cli.stages.label import LabelOutcome

PathLike = str | Path
# The options whose stage parameter is spelt otherwise: option name -> the stage function's parameter.
LABEL_NAMES = {"video": "videos"}
EVAL_NAMES = {"representation": "representations", "method": "methods", "splits": "n_splits", "jobs": "n_jobs"}
# The stage functions' parameters that are no setting.
STAGE_ONLY = ("target", "store_path", "out_dir", "overrides", "reporter", "announce")
# predict's and live's settings that are `PredictConfig` fields (the rest are perception's, `ExtractConfig`).
PREDICT_FIELDS = ("smoothing", "events", "features", "frame_rate")
# How long closing a live iterator waits for its loop to see the next frame and stop.
LIVE_STOP_S = 10.0


def _reporter(progress: bool) -> Reporter:
    return Reporter() if progress else QUIET


def _take(settings: dict[str, Any], names: Sequence[str], renamed: Mapping[str, str] | None = None) -> dict:
    """The settings among `names`, removed from `settings` (under the stage's spelling where `renamed` has one)."""
    renamed = renamed or {}
    return {renamed.get(name, name): settings.pop(name) for name in list(settings) if name in names}


def _refuse_unknown(command: str, settings: Mapping[str, Any], known: Sequence[str]) -> None:
    if settings:
        name = next(iter(settings))
        raise InputError(f"{command}: no setting {name!r}; the settings are {', '.join(sorted(known))}")


def _perception(settings: dict[str, Any]):
    """The `ExtractConfig` of perception settings, as `extract` and `predict` build it: the profile's values for
    the settings not given."""
    from handover_cli.perception.profiles import DEFAULT_PROFILE, profile_options
    from handover_cli.stages.extract import extract_config

    profile = settings.pop("profile", DEFAULT_PROFILE)
    return extract_config(**profile_options(profile, settings, set(settings)))


def _smoothing(value: SmoothingConfig | Mapping[str, Any] | str | None, auto: bool) -> SmoothingConfig | str | None:
    """A decision rule given as a `SmoothingConfig`, its fields as a dict, or a method name ("hysteresis"); with
    `auto` (train and eval), "auto" stays: chosen on training videos."""
    if value is None or (auto and value == "auto") or isinstance(value, SmoothingConfig):
        return value
    return build(SmoothingConfig, **({"method": value} if isinstance(value, str) else value))


def read_store(path: PathLike, *, progress: bool = True) -> FeatureStore:
    """A feature store (the legacy layout too) with its label journal rolled forward, as every command opens it."""
    from handover_cli.labels.book import open_store

    return open_store(Path(path), notice=_reporter(progress).notice)


def extract(
    inputs: PathLike | Sequence[PathLike],
    output: PathLike,
    *,
    overwrite: bool = False,
    ray: str | None = None,
    ray_workers: int | None = None,
    ray_gpus_per_worker: float | None = None,
    modules: dict | None = None,
    progress: bool = True,
    **settings: Any,
) -> ExtractSummary:
    """`handover extract`: detections on every frame of `inputs` (frames folders, images, videos) into the feature
    store `output`; returns its `ExtractSummary`. Settings: `ExtractConfig`'s fields (`profile`, `object_classes`,
    `device`, ...). `ray`: `local`, `auto` or a cluster's address; `modules`: perception modules to use instead
    of the profile's (e.g. fakes in tests)."""
    from handover_cli.stages.extract import extract as run_extract
    from handover_cli.stages.extract import extract_on_ray, ray_options

    paths = [Path(inputs)] if isinstance(inputs, str | Path) else [Path(path) for path in inputs]
    config = _perception(settings)
    on_ray = ray_options(ray, ray_workers, ray_gpus_per_worker)
    if on_ray is None:
        return run_extract(
            paths, Path(output), config, overwrite=overwrite, reporter=_reporter(progress), modules=modules
        )
    if modules is not None:
        on_ray = dataclasses.replace(on_ray, modules=lambda _config: modules)
    return extract_on_ray(paths, Path(output), config, on_ray, overwrite=overwrite, reporter=_reporter(progress))


def label(target: PathLike, *, progress: bool = True, **settings: Any) -> LabelOutcome | None:
    """`handover label`: labels onto a feature store or frames folder from `csv_path`, `video` ("cam1=1"
    strings), `ranges` ("cam1:0-120=1"), `source` (`--from`: another store, journal or frames folder), `clear`;
    `summary=True` counts them; `serve=True` runs the browser labeller until interrupted (its URL is printed).
    Returns the `LabelOutcome` (the journal's new `LabelEvent`s, what was skipped, the summary); None after
    serving."""
    from handover_cli.stages.label import label as run_label

    known = [name for name in inspect.signature(run_label).parameters if name not in STAGE_ONLY]
    known = [{value: key for key, value in LABEL_NAMES.items()}.get(name, name) for name in known]
    given = _take(settings, known, LABEL_NAMES)
    _refuse_unknown("label", settings, known)
    for name in ("csv_path", "source", "output", "frames"):
        if given.get(name) is not None:
            given[name] = Path(given[name])
    for name in ("videos", "ranges"):
        if isinstance(given.get(name), str):
            given[name] = [given[name]]
    return run_label(Path(target), reporter=_reporter(progress), **given)


def train(feats: PathLike, output: PathLike, *, progress: bool = True, **settings: Any) -> TrainMetrics:
    """`handover train`: one classifier on a labelled feature store, written as the run folder `output`
    (model.pt, config.json, metrics.json); returns its `TrainMetrics`. Settings: `TrainConfig`'s fields
    (`representation`, `method`, `preset`, `window`, `smoothing`: "auto", a method name or a rule as for `predict`,
    ...) and `frame_rate`; the preset's and the method's defaults fill the rest, as on the command line."""
    from handover_cli.learning.presets import make_config
    from handover_cli.stages.train import train as run_train

    stage = _take(settings, ["frame_rate"])
    if "smoothing" in settings:
        settings["smoothing"] = _smoothing(settings["smoothing"], auto=True)
    return run_train(Path(feats), Path(output), make_config(**settings), _reporter(progress), **stage)


def evaluate(feats: PathLike, output: PathLike, *, progress: bool = True, **settings: Any) -> dict[str, Metrics]:
    """`handover eval`: representations × methods fitted and scored over saved splits, written to `output`;
    returns the `Metrics` per protocol ("frame", "video", "paper", "stream"). Settings: `representation` and
    `method` (a name, a list, "a,b" or "all"), `splits` (N or "loo"), `split_by`, `splits_file`,
    `test_fraction`, `seed`, `preset`, `frame_rate`, `jobs` (processes fitting side by side; 0: one per CPU), and
    any other `TrainConfig` field for every fit."""
    from handover_cli.stages.evaluate import evaluate as run_evaluate

    names = [
        *EVAL_NAMES,
        *(name for name in inspect.signature(run_evaluate).parameters if name not in EVAL_NAMES.values()),
    ]
    stage = _take(settings, [name for name in names if name not in STAGE_ONLY], EVAL_NAMES)
    for name in ("representations", "methods"):
        if isinstance(stage.get(name), str):
            stage[name] = [stage[name]]
    if stage.get("splits_file") is not None:
        stage["splits_file"] = Path(stage["splits_file"])
    if "smoothing" in settings:
        settings["smoothing"] = _smoothing(settings["smoothing"], auto=True)
    return run_evaluate(Path(feats), Path(output), overrides=settings, reporter=_reporter(progress), **stage)


def _predict_config(model: PathLike, settings: dict[str, Any], **paths: PathLike | None):
    from handover_cli.stages.predict_session import PredictConfig

    given = _take(settings, PREDICT_FIELDS)
    if "smoothing" in given:
        given["smoothing"] = _smoothing(given["smoothing"], auto=False)
    paths = {name: None if path is None else Path(path) for name, path in paths.items()}
    return PredictConfig(model=Path(model), extract=_perception(settings), **paths, **given)


def _line(text: str) -> BaseModel:
    data = json.loads(text)
    live = "latency_s" in data
    if "event" in data:
        return (LiveOnsetEvent if live else OnsetEvent).model_validate(data)
    return (LivePredictionLine if live else PredictionLine).model_validate(data)


def predict(
    inputs: PathLike | Sequence[PathLike],
    model: PathLike,
    *,
    output: PathLike | None = None,
    annotate: PathLike | None = None,
    modules: dict | None = None,
    progress: bool = True,
    **settings: Any,
) -> list[PredictionLine | OnsetEvent]:
    """`handover predict`: every frame of `inputs` (images, folders, videos, feature stores) classified by the run
    folder `model`; returns the lines it writes (to `output` when given), `PredictionLine`s and `OnsetEvent`s.
    Settings: `smoothing` (a `SmoothingConfig`, its fields as a dict, or "ema"/"hysteresis"; default: the
    model's rule), `events`, `features`, `frame_rate`, and for pixels the perception settings of `extract`."""
    from handover_cli.stages.predict import predict as run_predict

    paths = [Path(inputs)] if isinstance(inputs, str | Path) else [Path(path) for path in inputs]
    with tempfile.TemporaryDirectory(prefix="handover-predict-") as scratch:
        written = Path(output) if output is not None else Path(scratch) / "predictions.jsonl"
        config = _predict_config(model, settings, output=written, annotate=annotate)
        run_predict(paths, config, modules=modules, reporter=_reporter(progress))
        return [_line(text) for text in written.read_text(encoding="utf-8").splitlines() if text.strip()]


class _Lines(io.TextIOBase):
    """Where the live loop writes its JSON lines: each parsed onto a queue; once the iterator is closed, a write
    ends the loop (as a closed stdout does)."""

    def __init__(self):
        self.lines: queue.Queue = queue.Queue()
        self.stopped = threading.Event()

    def write(self, text: str) -> int:
        from handover_cli.stages.predict_output import ReaderGone

        if self.stopped.is_set():
            raise ReaderGone
        for line in text.splitlines():
            if line.strip():
                self.lines.put(_line(line))
        return len(text)


_END = object()


def live(
    model: PathLike,
    *,
    camera: int | None = None,
    source: str | None = None,
    realtime: bool = False,
    modules: dict | None = None,
    progress: bool = True,
    **settings: Any,
) -> Iterator[LivePredictionLine | LiveOnsetEvent]:
    """`handover predict --camera N | --source URL`: yields each `LivePredictionLine` and `LiveOnsetEvent` as its
    frame is decided, until the source ends (a file), fails (its one-line `SourceFault` is raised) or the loop
    over it stops (closing the iterator releases the source at its next frame). Settings: `LiveOptions`' fields
    (`max_latency`, `stall_timeout`, `events_only`, `preview`) and `predict`'s."""
    from handover_cli.stages.live.pipeline import check_live_options, live_predict, source_opener

    if not check_live_options({name for name, value in (("camera", camera), ("source", source)) if value is not None}):
        raise InputError("live: give camera=N (a local camera) or source=URL (a stream, or a video file)")
    options = build(LiveOptions, **_take(settings, list(LiveOptions.model_fields)))
    config = _predict_config(model, settings)
    opener = source_opener(camera, source, realtime, [], None)
    lines = _Lines()
    reporter = _reporter(progress)

    def run() -> None:
        try:
            live_predict(opener, config, options, modules=modules, reporter=reporter, out=lines)
        except BaseException as err:  # handed to the iterator, which raises it in the caller's thread
            lines.lines.put(err)
        finally:
            lines.lines.put(_END)

    thread = threading.Thread(target=run, name="handover-live", daemon=True)
    thread.start()
    try:
        while (item := lines.lines.get()) is not _END:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        lines.stopped.set()
        thread.join(LIVE_STOP_S)
