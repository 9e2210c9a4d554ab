"""`slice` and `extract`: videos into frames, frames into a feature store."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import options, signatures
from handover_cli.cli.main import command, progress
from handover_cli.config import EVERY, SLICE_FORMAT, SLICE_QUALITY, ExtractConfig


@command("slice", aliases=("slice-video",))
def slice_cmd(
    inputs: Annotated[list[Path], typer.Argument(metavar="VIDEO_OR_DIR", help="Video files, or folders of videos.")],
    output: Annotated[
        Path,
        typer.Option(
            "--output", "-o", metavar="FRAMES_DIR", help="Frames go to FRAMES_DIR/<video>/, a manifest to frames.json."
        ),
    ],
    every: Annotated[
        int, typer.Option("--every", metavar="N", help="Keep frames 0, N, 2N, ... (the paper kept every 10th).")
    ] = EVERY,
    fps: Annotated[
        float | None,
        typer.Option("--fps", metavar="F", help="Instead keep F frames per second of video time (not with --every)."),
    ] = None,
    start: Annotated[float | None, typer.Option("--start", metavar="S", help="Skip frames before S seconds.")] = None,
    end: Annotated[float | None, typer.Option("--end", metavar="S", help="Stop before S seconds.")] = None,
    fmt: Annotated[str, typer.Option("--format", metavar="jpg|png", help="Image format of the frames.")] = SLICE_FORMAT,
    quality: Annotated[
        int, typer.Option("--quality", metavar="Q", help="JPEG quality, 1-100 (png is lossless).")
    ] = SLICE_QUALITY,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Rewrite frames that are already there.")] = False,
) -> None:
    """Cut videos into frames (every Nth, or resampled by time) with a manifest.

    Re-running skips frames already written. Prints the manifest's path on stdout.
    """
    from handover_cli import api
    from handover_cli.stages.slice import MANIFEST_NAME

    api.slice_videos(
        inputs, output, every=every, fps=fps, start=start, end=end, fmt=fmt, quality=quality, overwrite=overwrite,
        progress=progress(),
    )  # fmt: skip
    typer.echo(output / MANIFEST_NAME)


@command("extract", deprecated=("extract-features",))
@signatures.groups(perception=options.perception)
def extract_cmd(
    ctx: typer.Context,
    inputs: Annotated[
        list[Path],
        typer.Argument(metavar="INPUT", help="Frames folders (with or without frames.json), image files or videos."),
    ],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="FEATS_JSON", help="The feature store to write.")],
    object_classes: Annotated[
        list[str],
        typer.Option(
            "--object-classes",
            "--object-class",
            metavar="NAME",
            help="Object class, COCO name (repeatable; `any`: all but person).",
            rich_help_panel=options.PERCEPTION,
        ),
    ] = tuple(signatures.default_of(ExtractConfig, "object_classes")),
    perception: dict = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the store and discard an interrupted run.")
    ] = False,
    shard: Annotated[
        str | None,
        typer.Option(
            "--shard",
            rich_help_panel=options.CLUSTER,
            metavar="K/N",
            help="Only the Kth of N parts of the frames, by key (see `handover merge`).",
        ),
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            rich_help_panel=options.CLUSTER,
            metavar="local|auto|ADDRESS",
            help="Run the models on Ray workers: `local`, a Ray started for this command; `auto`, the running cluster.",
        ),
    ] = None,
    ray_workers: Annotated[
        int | None,
        typer.Option(
            "--ray-workers",
            rich_help_panel=options.CLUSTER,
            metavar="N",
            help="Ray actors (default: one per GPU, else one per node).",
        ),
    ] = None,
    ray_gpus_per_worker: Annotated[
        float | None,
        typer.Option(
            "--ray-gpus-per-worker",
            rich_help_panel=options.CLUSTER,
            metavar="G",
            help="GPUs per Ray actor (default: 1 with GPUs, else 0).",
        ),
    ] = None,
) -> None:
    """Run object, body-keypoint and head-pose detection on frames into a feature store.

    Resumable: re-running the same command after an interruption continues where it stopped.
    Prints a one-line JSON summary on stdout.
    """
    from handover_cli import api
    from handover_cli.stages.extract import extract_config

    chosen = {**perception, "object_classes": object_classes, "shard": shard}
    given = signatures.given_options(ctx)
    # the options given only: the API fills the rest from the profile (`api.resolved`)
    config = extract_config(**{name: value for name, value in chosen.items() if name in given})
    summary = api.extract(
        inputs, output, config, overwrite=overwrite, ray=ray, ray_workers=ray_workers,
        ray_gpus_per_worker=ray_gpus_per_worker, progress=progress(),
    )  # fmt: skip
    typer.echo(summary.model_dump_json())


@command("merge")
def merge_cmd(
    stores: Annotated[
        list[Path], typer.Argument(metavar="FEATS_JSON", help="Feature stores, e.g. the shards of a run.")
    ],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="ALL_JSON", help="The merged store to write.")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace ALL_JSON if it exists.")] = False,
) -> None:
    """Merge feature stores of one extract run (e.g. its --shard K/N parts) into one, in the run's frame order.

    Refuses stores made with other models, weights, settings or object classes, and a frame two stores
    disagree on; labels are kept. Prints a one-line JSON summary on stdout.
    """
    from handover_cli import api

    summary = api.merge(stores, output, overwrite=overwrite, progress=progress())
    typer.echo(summary.model_dump_json())
