"""The pipeline's commands: `extract`, `label`, `train`, `evaluate` (`eval`), `predict`, `live` (`predict
--camera/--source`), `slice_videos` (`slice`), `merge`, and `read_store`."""

from __future__ import annotations

import dataclasses
import queue
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from handover_cli.api.checks import PathLike, as_paths, check, reporter_of, typed
from handover_cli.config import (
    EVERY,
    SLICE_FORMAT,
    SLICE_QUALITY,
    EvalConfig,
    EvalOptions,
    ExtractConfig,
    LabelOptions,
    LiveOptions,
    SmoothingConfig,
    TrainConfig,
    UnshapedRule,
    build,
    check_profile,
    decision_rule,
)
from handover_cli.errors import ConfigError, InputError
from handover_cli.schemas import (
    FeatureStore,
    FramesManifest,
    LiveOnsetEvent,
    LivePredictionLine,
    Metrics,
    OnsetEvent,
    PredictionLine,
    TrainMetrics,
)

if TYPE_CHECKING:  # the stages load torch: imported when called
    from handover_cli.stages.extract import ExtractSummary, MergeSummary
    from handover_cli.stages.label import LabelOutcome

# predict's and live's settings that are `PredictConfig` fields (the rest are perception's, `ExtractConfig`).
PREDICT_FIELDS = ("smoothing", "events", "features", "frame_rate")
# The rule's shape, given flat as on the command line (`ema_tau=2.0` for `--ema-tau 2`) or inside `smoothing`.
RULE = ("ema_alpha", "ema_tau", "on", "off", "min_frames", "min_duration")
# The image baselines' settings as on the command line (`image_option=["resolution=96"]`), or as the dict `extra`.
IMAGE = ("image_option", "no_pretrained")
# How long closing a live iterator waits for its loop to see the next frame and stop.
LIVE_STOP_S = 10.0


def _take(settings: dict[str, Any], names: Sequence[str]) -> dict:
    """The settings among `names`, removed from `settings`."""
    return {name: settings.pop(name) for name in list(settings) if name in names}


def _refuse_unknown(command: str, settings: Mapping[str, Any], known: Sequence[str]) -> None:
    if settings:
        name = next(iter(settings))
        raise InputError(f"{command}: no setting {name!r}; the settings are {', '.join(sorted(known))}")


def _perception(settings: dict[str, Any]):
    """The `ExtractConfig` of perception settings, as `extract` and `predict` build it: the profile's values for
    the settings not given."""
    from handover_cli.stages.extract import profile_config

    # a weights file may be a Path, as on the command line (`extract_config` turns it into the field's text)
    values = {name: str(value) if isinstance(value, Path) else value for name, value in settings.items()}
    # the profile is text here, as it is to typer; `profile_config` checks its name in the command's words
    check(_take(values, ["profile"]), check_profile)
    check(values, ExtractConfig)
    return profile_config(settings, settings)


def _rule(
    smoothing: SmoothingConfig | Mapping[str, Any] | str | None, settings: dict[str, Any], auto: bool
) -> SmoothingConfig | str | None:
    """The decision rule `smoothing` (a `SmoothingConfig`, its fields as a dict, or a method name: "hysteresis")
    shaped by the `RULE` settings, which it takes out of `settings` (`config.decision_rule`); with `auto` (train
    and eval), "auto" stays: chosen on training videos."""
    check({"smoothing": smoothing}, _rule)
    shape = _take(settings, RULE)
    if isinstance(smoothing, Mapping):
        check(smoothing, SmoothingConfig)
    check(shape, SmoothingConfig)
    try:
        return decision_rule(smoothing, shape, auto)
    except UnshapedRule as err:
        raise ConfigError(err.field, "shapes a rule; give smoothing='ema' or 'hysteresis' with it", err.value) from None


def _rule_setting(settings: dict[str, Any], auto: bool) -> None:
    """`settings`' rule (`smoothing` and the `RULE` settings) as the one `smoothing` a config holds, when given."""
    if "smoothing" in settings or any(name in settings for name in RULE):
        settings["smoothing"] = _rule(settings.pop("smoothing", None), settings, auto)


def _training(settings: dict[str, Any]) -> None:
    """`settings` as `TrainConfig` fields, checked: the rule as one `smoothing`, the `IMAGE` settings as `extra`."""
    from handover_cli.learning.image_settings import image_extra

    _rule_setting(settings, auto=True)
    image = _take(settings, IMAGE)
    if image:
        check(image, image_extra)
        if "extra" in settings:
            raise ConfigError(next(iter(image)), "give the image settings as extra or as image_option, not both")
        settings["extra"] = image_extra(**image)
    check(settings, TrainConfig)


@typed
def read_store(path: PathLike, *, progress: bool = True) -> FeatureStore:
    """A feature store (the legacy layout too) with its label journal rolled forward, as every command opens it."""
    from handover_cli.labels.book import open_store

    return open_store(Path(path), notice=reporter_of(progress).notice)


@typed
def slice_videos(
    inputs: PathLike | Sequence[PathLike],
    output: PathLike,
    *,
    every: int = EVERY,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    fmt: str = SLICE_FORMAT,
    quality: int = SLICE_QUALITY,
    overwrite: bool = False,
    progress: bool = True,
) -> FramesManifest:
    """`handover slice`: the frames of `inputs` (videos, folders of videos) into `output`/<video>/, every `every`th
    or `fps` a second (`fmt`: `--format`); returns the `FramesManifest` written to `output`/frames.json."""
    from handover_cli.stages.slice import slice_videos as run_slice

    return run_slice(
        as_paths(inputs), Path(output), every=every, fps=fps, start=start, end=end, fmt=fmt, quality=quality,
        overwrite=overwrite, reporter=reporter_of(progress),
    )  # fmt: skip


@typed
def merge(
    stores: PathLike | Sequence[PathLike], output: PathLike, *, overwrite: bool = False, progress: bool = True
) -> MergeSummary:
    """`handover merge`: the stores of one extract run's parts (`--shard K/N`) as one store `output`; returns its
    `MergeSummary`."""
    from handover_cli.stages.extract import merge_stores

    return merge_stores(as_paths(stores), Path(output), overwrite=overwrite, reporter=reporter_of(progress))


@typed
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

    paths = as_paths(inputs)
    config = _perception(settings)
    on_ray = ray_options(ray, ray_workers, ray_gpus_per_worker)
    if on_ray is None:
        return run_extract(
            paths, Path(output), config, overwrite=overwrite, reporter=reporter_of(progress), modules=modules
        )
    if modules is not None:
        on_ray = dataclasses.replace(on_ray, modules=lambda _config: modules)
    return extract_on_ray(paths, Path(output), config, on_ray, overwrite=overwrite, reporter=reporter_of(progress))


@typed
def label(target: PathLike, *, progress: bool = True, **settings: Any) -> LabelOutcome | None:
    """`handover label`: labels onto a feature store or frames folder from `csv_path`, `video` ("cam1=1"
    strings), `ranges` ("cam1:0-120=1"), `source` (`--from`: another store, journal or frames folder), `clear`;
    `summary=True` counts them; `serve=True` runs the browser labeller until interrupted (its URL is printed).
    Returns the `LabelOutcome` (the journal's new `LabelEvent`s, what was skipped, the summary); None after
    serving."""
    from handover_cli.stages.label import label as run_label

    known = list(LabelOptions.model_fields)
    _refuse_unknown("label", {name: value for name, value in settings.items() if name not in known}, known)
    for name in ("csv_path", "source", "output", "frames"):
        if isinstance(settings.get(name), str):
            settings[name] = Path(settings[name])
    for name in ("video", "ranges"):
        if isinstance(settings.get(name), str | Iterable):  # one or many, read once (a generator too)
            settings[name] = [settings[name]] if isinstance(settings[name], str) else list(settings[name])
    check(settings, LabelOptions)
    return run_label(Path(target), build(LabelOptions, **settings), reporter=reporter_of(progress))


@typed
def train(
    feats: PathLike | Sequence[PathLike], output: PathLike, *, progress: bool = True, **settings: Any
) -> TrainMetrics:
    """`handover train`: one classifier on a labelled feature store (or a base store and kept clips), written as
    the run folder `output` (model.pt, config.json, metrics.json); returns its `TrainMetrics`. Settings:
    `TrainConfig`'s fields
    (`representation`, `method`, `preset`, `window`, `smoothing`: "auto", a method name or a rule as for `predict`,
    ...), the rule's shape (`ema_tau`, `min_frames`, ...), `image_option` and `no_pretrained` (or `extra`) and
    `frame_rate`; the preset's and the method's defaults
    fill the rest, as on the command line."""
    from handover_cli.learning.option_values import make_config
    from handover_cli.stages.train import train as run_train

    stage = _take(settings, ["frame_rate"])
    check(stage, run_train)
    _training(settings)
    paths = as_paths(feats)
    return run_train(paths, Path(output), make_config(**settings), reporter_of(progress), **stage)


@typed
def evaluate(
    feats: PathLike, output: PathLike, *, seeds: str | None = None, progress: bool = True, **settings: Any
) -> dict[str, Metrics]:
    """`handover eval`: representations × methods fitted and scored over saved splits, written to `output`;
    returns the `Metrics` per protocol ("frame", "video", "paper", "stream"). Settings: `representation` and
    `method` (a name, a list, "a,b" or "all"), `splits` (N or "loo"), `split_by`, `splits_file`,
    `test_fraction`, `seed` (or `seeds`, "A-B" or "A,B,...": once per fold seed, pooled), `preset`, `frame_rate`,
    `jobs` (processes fitting side by side; 0: one per CPU), and any other `TrainConfig` field for every fit."""
    from handover_cli.stages.evaluate import evaluate as run_evaluate
    from handover_cli.stages.evaluate_seeds import evaluate_each

    check(settings, EvalConfig)
    given = _take(settings, [field.name for field in dataclasses.fields(EvalOptions)])
    for name in ("representation", "method"):
        if isinstance(given.get(name), str):
            given[name] = [given[name]]
    if isinstance(given.get("splits_file"), str):
        given["splits_file"] = Path(given["splits_file"])
    check(given, EvalOptions)
    _training(settings)
    options = EvalOptions(**given)
    return evaluate_each(Path(feats), Path(output), seeds, run_evaluate, options, settings, reporter_of(progress))


def _predict_config(model: PathLike, settings: dict[str, Any], **paths: PathLike | None):
    from handover_cli.config import PredictConfig

    _rule_setting(settings, auto=False)
    given = _take(settings, PREDICT_FIELDS)
    check(given, PredictConfig)
    paths = {name: None if path is None else Path(path) for name, path in paths.items()}
    return PredictConfig(model=Path(model), extract=_perception(settings), **paths, **given)


@typed
def predict(
    inputs: PathLike | Sequence[PathLike],
    model: PathLike,
    *,
    output: PathLike | None = None,
    annotate: PathLike | None = None,
    keep_events: PathLike | None = None,
    modules: dict | None = None,
    progress: bool = True,
    **settings: Any,
) -> list[PredictionLine | OnsetEvent]:
    """`handover predict`: every frame of `inputs` (images, folders, videos, feature stores) classified by the run
    folder `model`; returns the lines it writes (to `output` when given), `PredictionLine`s and `OnsetEvent`s;
    `keep_events`, a folder for each handover_start's clip (as `--keep-events`).
    Settings: `smoothing` (a `SmoothingConfig`, its fields as a dict, or "ema"/"hysteresis"; default: the
    model's rule) and its shape (`ema_alpha`, `ema_tau`, `on`, `off`, `min_frames`, `min_duration`), `events`,
    `features`, `frame_rate`, and for pixels the perception settings of `extract`."""
    from handover_cli.stages.predict import predict as run_predict

    paths = as_paths(inputs)
    config = _predict_config(model, settings, output=output, annotate=annotate, keep_events=keep_events)
    lines: list[PredictionLine | OnsetEvent] = []
    run_predict(paths, config, modules=modules, reporter=reporter_of(progress), emit=lines.append)
    return lines


class _Lines:
    """Where the live loop hands its lines: each put on a queue; once the iterator is closed, a line ends the loop
    (as a closed stdout does)."""

    def __init__(self):
        self.lines: queue.Queue = queue.Queue()
        self.stopped = threading.Event()

    def __call__(self, line: BaseModel) -> None:
        from handover_cli.session.output import ReaderGone

        if self.stopped.is_set():
            raise ReaderGone
        self.lines.put(line)


_END = object()


@typed
def live(
    model: PathLike,
    *,
    camera: int | None = None,
    source: str | None = None,
    realtime: bool = False,
    keep_events: PathLike | None = None,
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
    live_settings = _take(settings, list(LiveOptions.model_fields))
    check(live_settings, LiveOptions)
    options = build(LiveOptions, **live_settings)
    config = _predict_config(model, settings, keep_events=keep_events)
    opener = source_opener(camera, source, realtime, [], None)
    lines = _Lines()
    reporter = reporter_of(progress)

    def run() -> None:
        try:
            live_predict(opener, config, options, modules=modules, reporter=reporter, emit=lines)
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
