"""The commands around the pipeline: `render_skeleton` (`render-skeleton`), `finetune_detector`
(`finetune-detector`), and `models list` / `fetch` and `datasets list` / `fetch` as `models_list`, `models_fetch`,
`datasets_list` and `datasets_fetch`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from handover_cli import datasets
from handover_cli.api.checks import PathLike, reporter_of, typed
from handover_cli.config import SKELETON_SIZE, FinetuneConfig
from handover_cli.datasets import DEFAULT_DEADLINE_S, DEFAULT_ROOT, DatasetStatus, FetchResult

if TYPE_CHECKING:  # the stages and the models load torch: imported when called
    from handover_cli.perception.weights import WeightStatus
    from handover_cli.schemas import DetectorMetrics


def _names(names: str | Sequence[str]) -> list[str]:
    return [names] if isinstance(names, str) else list(names)


@typed
def render_skeleton(
    feats: PathLike,
    output: PathLike,
    *,
    size: int = SKELETON_SIZE,
    source_size: str | None = None,
    progress: bool = True,
) -> list[Path]:
    """`handover render-skeleton`: each frame of the store `feats` drawn as the skeleton baseline sees it, a PNG
    under `output`/<video>/ (`source_size`: "WxH", for legacy stores); returns the files, in store order."""
    from handover_cli.stages.render_skeleton import render_skeleton_images

    return render_skeleton_images(Path(feats), Path(output), size, source_size, reporter_of(progress))


@typed
def finetune_detector(config: FinetuneConfig, output: PathLike, *, progress: bool = True) -> DetectorMetrics:
    """`handover finetune-detector`: the object detector fine-tuned as `config` says (`FinetuneConfig(coco=FILE,
    images=DIR, categories=["apple"], iterations=...)`: the COCO-format subset of `categories`), written as the
    run folder `output` (detector.pt, config.json, metrics.json); returns its `DetectorMetrics`."""
    from handover_cli.stages.finetune_detector import finetune_config
    from handover_cli.stages.finetune_detector import finetune_detector as run_finetune

    # checked as the command's options are (the architecture's name in its words)
    config = finetune_config(**config.model_dump())
    return run_finetune(config, Path(output), reporter_of(progress))


@typed
def models_list(*, headpose_weights: PathLike | None = None, progress: bool = True) -> list[WeightStatus]:
    """`handover models list`: each model's weights, where they are looked up and whether they are present (the
    rows `--json` prints); `headpose_weights`, a Hopenet file to check instead of the default lookup."""
    from handover_cli.perception import list_models

    path = None if headpose_weights is None else Path(headpose_weights)
    return list_models(path, reporter_of(progress))


@typed
def models_fetch(
    names: str | Sequence[str] = (),
    *,
    url: str | None = None,
    headpose_weights: PathLike | None = None,
    profile: str | None = None,
    progress: bool = True,
) -> list[Path]:
    """`handover models fetch`: the named models' weights downloaded (none named: the missing ones of `profile`,
    or of accurate and fast); returns the files fetched."""
    from handover_cli.perception import fetch_models

    path = None if headpose_weights is None else Path(headpose_weights)
    return fetch_models(_names(names), url, path, reporter_of(progress), profile=profile)


@typed
def datasets_list(*, root: PathLike = DEFAULT_ROOT, progress: bool = True) -> list[DatasetStatus]:
    """`handover datasets list`: each known dataset, where it goes under `root` and whether it is present (its
    sha256 checked); the rows `--json` prints."""
    return datasets.list_datasets(Path(root), reporter_of(progress))


@typed
def datasets_fetch(
    name: str,
    *,
    root: PathLike = DEFAULT_ROOT,
    url: str | None = None,
    deadline: float = DEFAULT_DEADLINE_S,
    progress: bool = True,
) -> FetchResult:
    """`handover datasets fetch`: the dataset `name` downloaded to `root`/<name>/ (from `url`, a mirror, when
    given), checked against its pinned sha256; returns the `FetchResult` (its path, fetched or present)."""
    return datasets.fetch(name, Path(root), url, reporter=reporter_of(progress), deadline=deadline)
