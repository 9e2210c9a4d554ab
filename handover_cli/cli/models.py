"""`models` and `datasets` (list and fetch what the toolkit downloads), `render-skeleton` and
`finetune-detector`: the commands around the pipeline rather than in it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import options, signatures
from handover_cli.cli.main import Group, app, command, progress
from handover_cli.config import SKELETON_SIZE, FinetuneConfig
from handover_cli.datasets import DEFAULT_DEADLINE_S, DEFAULT_ROOT

models_app = typer.Typer(
    help="List and fetch the pretrained weights the perception modules use.", no_args_is_help=True, cls=Group
)
app.add_typer(models_app, name="models")
datasets_app = typer.Typer(
    help="List and fetch public datasets (downloaded, checked by sha256).", no_args_is_help=True, cls=Group
)
app.add_typer(datasets_app, name="datasets")


@command("list", target=models_app)
def models_list_cmd(
    as_json: Annotated[bool, typer.Option("--json", help="JSON on stdout instead of TSV.")] = False,
    headpose_weights: Annotated[
        Path | None,
        typer.Option("--headpose-weights", metavar="PATH", help="Hopenet file to check instead of the default lookup."),
    ] = None,
) -> None:
    """Each model, its weight file, where it is looked up, and whether it is present.

    stdout: tab-separated `name role file size_mib status path` with a header line (or `--json`);
    a table for humans on stderr.
    """
    from handover_cli import api
    from handover_cli.perception import models_text

    typer.echo(models_text(api.models_list(headpose_weights=headpose_weights, progress=progress()), as_json), nl=False)


@command("fetch", target=models_app)
def models_fetch_cmd(
    names: Annotated[
        list[str],
        typer.Argument(
            metavar="NAME", help="Models to fetch (see `handover models list`); default: the profile's missing ones."
        ),
    ] = None,
    url: Annotated[
        str | None,
        typer.Option("--url", metavar="URL", help="Where to download hopenet from (default: the official release)."),
    ] = None,
    headpose_weights: Annotated[
        Path | None,
        typer.Option("--headpose-weights", metavar="PATH", help="Where to save hopenet instead of the default lookup."),
    ] = None,
    profile: Annotated[
        str | None,
        typer.Option(
            "--profile",
            metavar=options.PROFILE_METAVAR,
            help="Without NAME: that profile's models (default: accurate and fast).",
        ),
    ] = None,
) -> None:
    """Download weights into torch's hub cache (needs the network). Prints each file fetched on stdout."""
    from handover_cli import api

    fetched = api.models_fetch(
        names or [], url=url, headpose_weights=headpose_weights, profile=profile, progress=progress()
    )
    for path in fetched:
        typer.echo(str(path))


@command("list", target=datasets_app)
def datasets_list_cmd(
    as_json: Annotated[bool, typer.Option("--json", help="JSON on stdout instead of TSV.")] = False,
    root: options.DatasetsRoot = DEFAULT_ROOT,
) -> None:
    """Each known dataset, where it goes, and whether it is present (sha256 checked).

    stdout: tab-separated `name file size_bytes sha256 status path url description` with a header line
    (or `--json`); status is present, missing or mismatch. A table for humans on stderr.
    """
    from handover_cli import api
    from handover_cli.datasets import datasets_text

    typer.echo(datasets_text(api.datasets_list(root=root, progress=progress()), as_json), nl=False)


@command("fetch", target=datasets_app)
def datasets_fetch_cmd(
    name: Annotated[
        str, typer.Argument(metavar="NAME", help="A dataset `handover datasets list` names, e.g. kwan2020.")
    ],
    root: options.DatasetsRoot = DEFAULT_ROOT,
    url: Annotated[
        str | None, typer.Option("--url", metavar="URL", help="A mirror; the pinned sha256 still applies.")
    ] = None,
    deadline: Annotated[
        float, typer.Option("--deadline", metavar="S", help="Give up when the download is not done after S seconds.")
    ] = DEFAULT_DEADLINE_S,
) -> None:
    """Download a dataset to DIR/<name>/ (needs the network), checked against its pinned sha256.

    A file already there is checked and kept; one with another hash is refused, never overwritten.
    Prints the file's path on stdout.
    """
    from handover_cli import api

    typer.echo(str(api.datasets_fetch(name, root=root, url=url, deadline=deadline, progress=progress()).path))


@command("render-skeleton")
def render_skeleton_cmd(
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="Feature store (feats.json).")],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="DIR", help="Folder for the PNGs: <video>/<frame>.png.")
    ],
    size: Annotated[int, typer.Option("--size", metavar="PX", help="Image side in pixels.")] = SKELETON_SIZE,
    source_size: Annotated[
        str | None,
        typer.Option(
            "--source-size", metavar="WxH", help="WIDTHxHEIGHT of the frames, for legacy stores whose records lack it."
        ),
    ] = None,
) -> None:
    """Draw each frame's skeleton, object box and head direction on black (the skeleton baseline's input)."""
    from handover_cli import api

    api.render_skeleton(feats, output, size=size, source_size=source_size, progress=progress())


def finetune_settings(
    arch: Annotated[
        str,
        typer.Option(
            "--arch", metavar="resnet50|mobilenet", help="resnet50 (fasterrcnn_resnet50_fpn_v2) or mobilenet."
        ),
    ] = signatures.default_of(FinetuneConfig, "arch"),
    iterations: Annotated[
        int, typer.Option("--iterations", metavar="N", help="Training iterations (the paper: 6000).")
    ] = signatures.default_of(FinetuneConfig, "iterations"),
    batch_size: Annotated[
        int, typer.Option("--batch-size", metavar="N", help="Images per iteration (the paper: 2).")
    ] = signatures.default_of(FinetuneConfig, "batch_size"),
    lr: Annotated[
        float, typer.Option("--lr", metavar="LR", help="SGD learning rate (the paper: 1e-4).")
    ] = signatures.default_of(FinetuneConfig, "lr"),
    val_fraction: Annotated[
        float, typer.Option("--val-fraction", metavar="F", help="Images held out for the box AP.")
    ] = signatures.default_of(FinetuneConfig, "val_fraction"),
    min_size: Annotated[
        int, typer.Option("--min-size", metavar="PX", help="Shorter side the detector resizes images to.")
    ] = signatures.default_of(FinetuneConfig, "min_size"),
    max_size: Annotated[
        int, typer.Option("--max-size", metavar="PX", help="Longest side the detector resizes images to.")
    ] = signatures.default_of(FinetuneConfig, "max_size"),
    rois_per_image: Annotated[
        int, typer.Option("--rois-per-image", metavar="N", help="Proposals per image in the box head's loss.")
    ] = signatures.default_of(FinetuneConfig, "rois_per_image"),
    from_scratch: Annotated[
        bool, typer.Option("--from-scratch", help="Random initialisation, no COCO weights.")
    ] = signatures.default_of(FinetuneConfig, "from_scratch"),
    device: Annotated[
        str, typer.Option("--device", metavar="auto|cpu|cuda[:N]|mps", help="auto: cuda, mps, cpu.")
    ] = signatures.default_of(FinetuneConfig, "device"),
    seed: Annotated[
        int, typer.Option("--seed", metavar="N", help="Seed of the held-out split, shuffling and flips.")
    ] = signatures.default_of(FinetuneConfig, "seed"),
) -> None:
    """`FinetuneConfig`'s settings, each named and defaulted as its field."""


@command("finetune-detector")
@signatures.groups(settings=finetune_settings)
def finetune_detector_cmd(
    coco: Annotated[
        Path,
        typer.Option("--coco", metavar="FILE", help="COCO-format annotation file (e.g. instances_train2017.json)."),
    ],
    images: Annotated[Path, typer.Option("--images", metavar="DIR", help="Folder holding its images.")],
    categories: Annotated[
        list[str],
        typer.Option(
            "--categories", "--category", metavar="NAME", help="COCO category name to detect; repeat for several."
        ),
    ],
    output: Annotated[
        Path,
        typer.Option("--output", "-o", metavar="RUN_DIR", help="Run folder: detector.pt, config.json, metrics.json."),
    ],
    settings: dict = None,
) -> None:
    """Fine-tune the Faster R-CNN object detector on a COCO-format subset."""
    from handover_cli import api
    from handover_cli.stages.finetune_detector import finetune_config

    config = finetune_config(coco=coco, images=images, categories=categories, **settings)
    api.finetune_detector(config, output, progress=progress())
