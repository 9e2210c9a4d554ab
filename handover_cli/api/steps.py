"""The pipeline's commands: `extract`, `label`, `train`, `evaluate` (`eval`), `predict`, `live` (`predict
--camera/--source`), `slice_videos` (`slice`), `merge`, and `read_store`."""

from __future__ import annotations

import dataclasses
import queue
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import BaseModel

from handover_cli.api.checks import PathLike, as_paths, reporter_of, typed
from handover_cli.config import (
    DEFAULT_FRAME_RATE,
    EVERY,
    SLICE_FORMAT,
    SLICE_QUALITY,
    EvalOptions,
    ExtractConfig,
    LabelOptions,
    LiveOptions,
    PredictConfig,
    TrainConfig,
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
    from handover_cli.stages.live.pipeline import LiveSummary

# How long closing a live iterator waits for its loop to see the next frame and stop.
LIVE_STOP_S = 10.0


@typed
def resolved(config: ExtractConfig | None) -> ExtractConfig:
    """`config` (None: `ExtractConfig()`) with its profile's value for every field it was not given, checked as
    `extract` checks its options: a resolved config comes back as it is."""
    from handover_cli.perception.run_settings import profile_config

    config = config or ExtractConfig()
    given = config.model_fields_set
    return profile_config(config.model_dump(include=given), given)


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
    config: ExtractConfig | None = None,
    *,
    overwrite: bool = False,
    ray: str | None = None,
    ray_workers: int | None = None,
    ray_gpus_per_worker: float | None = None,
    modules: dict | None = None,
    progress: bool = True,
) -> ExtractSummary:
    """`handover extract`: detections on every frame of `inputs` (frames folders, images, videos) into the feature
    store `output`; returns its `ExtractSummary`. `config`: the perception (`ExtractConfig(profile="realtime")`;
    its profile's values for the fields not given, `resolved`). `ray`: `local`, `auto` or a cluster's address;
    `modules`: perception modules to use instead of the profile's (e.g. fakes in tests)."""
    from handover_cli.stages.extract import extract as run_extract
    from handover_cli.stages.extract import extract_on_ray, ray_options

    paths = as_paths(inputs)
    config = resolved(config)
    on_ray = ray_options(ray, ray_workers, ray_gpus_per_worker)
    if on_ray is None:
        return run_extract(
            paths, Path(output), config, overwrite=overwrite, reporter=reporter_of(progress), modules=modules
        )
    if modules is not None:
        on_ray = dataclasses.replace(on_ray, modules=lambda _config: modules)
    return extract_on_ray(paths, Path(output), config, on_ray, overwrite=overwrite, reporter=reporter_of(progress))


@typed
def label(
    target: PathLike,
    options: LabelOptions | None = None,
    *,
    announce: Callable[[str], None] = print,
    progress: bool = True,
) -> LabelOutcome | None:
    """`handover label`: labels onto a feature store or frames folder as `options` say: from `csv_path`, `video`
    (["cam1=1"]), `ranges` (["cam1:0-120=1"]), `source` (`--from`: another store, journal or frames folder),
    `clear`; `summary=True` counts them; `serve=True` runs the browser labeller until interrupted (its URL handed
    to `announce`). Returns the `LabelOutcome` (the journal's new `LabelEvent`s, what was skipped, the summary);
    None after serving."""
    from handover_cli.stages.label import label as run_label

    return run_label(Path(target), options or LabelOptions(), announce=announce, reporter=reporter_of(progress))


@typed
def train(
    feats: PathLike | Sequence[PathLike],
    output: PathLike,
    config: TrainConfig | None = None,
    *,
    frame_rate: float = DEFAULT_FRAME_RATE,
    progress: bool = True,
) -> TrainMetrics:
    """`handover train`: one classifier on a labelled feature store (or a base store and kept clips), written as
    the run folder `output` (model.pt, config.json, metrics.json); returns its `TrainMetrics`. `config`: what is
    fitted (`TrainConfig(method="mlp")`: the preset's and the method's defaults fill the fields not given);
    `frame_rate`: the time of frames that carry none."""
    from handover_cli.learning.option_values import check_budget
    from handover_cli.stages.train import train as run_train

    config = config or TrainConfig()
    check_budget(config)
    return run_train(as_paths(feats), Path(output), config, reporter_of(progress), frame_rate=frame_rate)


@typed
def evaluate(
    feats: PathLike,
    output: PathLike,
    protocol: EvalOptions | None = None,
    training: TrainConfig | None = None,
    *,
    seeds: str | None = None,
    progress: bool = True,
) -> dict[str, Metrics]:
    """`handover eval`: `protocol`'s representations × methods fitted and scored over saved splits, written to
    `output`; returns the `Metrics` per protocol ("frame", "video", "paper", "stream"). `protocol`: an
    `EvalOptions` (`representation`, `method`, `splits`, `split_by`, `seed`, `preset`, `jobs`, ...); `training`:
    the `TrainConfig` fields every fit takes, those it was given only (`TrainConfig(epochs=50)`: each method's
    defaults fill the rest), representation, method and preset being `protocol`'s; `seeds`: "A-B" or "A,B,...",
    once per fold seed, pooled."""
    from handover_cli.stages.evaluate import evaluate as run_evaluate
    from handover_cli.stages.evaluate_seeds import evaluate_each

    protocol = protocol or EvalOptions()
    overrides = {name: getattr(training, name) for name in training.model_fields_set} if training else {}
    for name in ("representation", "method", "preset"):
        if name in overrides:
            raise ConfigError(name, f"is the protocol's: give it as EvalOptions({name}=...)")
    return evaluate_each(Path(feats), Path(output), seeds, run_evaluate, protocol, overrides, reporter_of(progress))


@typed
def predict(
    inputs: PathLike | Sequence[PathLike],
    config: PredictConfig,
    *,
    modules: dict | None = None,
    collect: bool = True,
    progress: bool = True,
) -> list[PredictionLine | OnsetEvent]:
    """`handover predict`: every frame of `inputs` (images, folders, videos, feature stores) classified as `config`
    says (`PredictConfig(model=RUN_DIR, smoothing=..., extract=ExtractConfig(...))`; a perception field not
    given is the model's training store's, then its profile's); returns the lines, `PredictionLine`s and
    `OnsetEvent`s, also written to `config.output` when it is set. `collect=False`: the lines go to stdout (or
    `config.output`) only, as they are decided, as the command writes them, and the list returned is empty."""
    from handover_cli.stages.predict import predict as run_predict

    lines: list[PredictionLine | OnsetEvent] = []
    emit = lines.append if collect else None
    run_predict(as_paths(inputs), config, modules=modules, reporter=reporter_of(progress), emit=emit)
    return lines


@typed
def run_live(
    config: PredictConfig,
    options: LiveOptions,
    *,
    emit: Callable[[LivePredictionLine | LiveOnsetEvent], None] | None = None,
    modules: dict | None = None,
    progress: bool = True,
) -> LiveSummary:
    """`handover predict --camera N | --source URL`: the live loop on `options`' source (`LiveOptions(camera=0)`,
    `LiveOptions(source=URL, max_latency=1.0)`), until the source ends (a file), fails (its one-line
    `SourceFault`), Ctrl-C or SIGTERM; each line to `emit` as its frame is decided (None: to stdout or
    `config.output`, as the command writes them). Returns its `LiveSummary`; `live` is this loop as an iterator."""
    from handover_cli.stages.live.pipeline import live_predict, source_opener

    if (options.camera is None) == (options.source is None):
        raise InputError("live: give camera=N (a local camera) or source=URL (a stream, or a video file)")
    opener = source_opener(options.camera, options.source, options.realtime, config.annotate)
    return live_predict(opener, config, options, modules=modules, reporter=reporter_of(progress), emit=emit)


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
    config: PredictConfig, options: LiveOptions, *, modules: dict | None = None, progress: bool = True
) -> Iterator[LivePredictionLine | LiveOnsetEvent]:
    """`run_live` as an iterator: yields each `LivePredictionLine` and `LiveOnsetEvent` as its frame is decided,
    until the source ends (a file), fails (its one-line `SourceFault` is raised) or the loop over it stops
    (closing the iterator releases the source at its next frame)."""
    lines = _Lines()

    def run() -> None:
        try:
            run_live(config, options, emit=lines, modules=modules, progress=progress)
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
