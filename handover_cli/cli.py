"""The `handover` command line: options in, one stage call out. No logic lives here.

A user-caused error (HandoverError, or an OSError on a path) becomes one line on stderr and a non-zero
exit code; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import typer

from handover_cli import __version__
from handover_cli.console import Reporter
from handover_cli.errors import HandoverError
from handover_cli.learning import catalog

app = typer.Typer(
    name="handover",
    help="Recognise when a person is offering an object to a robot, from single RGB images.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
models_app = typer.Typer(help="List and fetch the pretrained weights the perception modules use.", no_args_is_help=True)
app.add_typer(models_app, name="models")
datasets_app = typer.Typer(help="List and fetch public datasets (downloaded, checked by sha256).", no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")

_state = {"quiet": False, "debug": False}


def reporter() -> Reporter:
    return Reporter(quiet=_state["quiet"])


def fail(message: str, code: int = 1) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _guarded(func: Callable) -> Callable:
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except HandoverError as err:
            if _state["debug"]:
                raise
            for line in str(err).splitlines() or [type(err).__name__]:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(err.exit_code) from None
        except OSError as err:
            if _state["debug"]:
                raise
            where = f"{err.filename}: " if err.filename else ""
            fail(f"{where}{err.strerror or err}; check the path and its permissions")
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None

    return wrapper


def command(name: str, *, aliases: tuple[str, ...] = (), target: typer.Typer = app) -> Callable:
    """Register one implementation under its short name and each long alias (help shows the alias)."""

    def register(func: Callable) -> Callable:
        guarded = _guarded(func)
        summary = (func.__doc__ or "").strip().splitlines()[0] if func.__doc__ else ""
        target.command(name, help=func.__doc__)(guarded)
        for alias in aliases:
            target.command(alias, help=f"Alias of [bold]{name}[/bold]. {summary}")(guarded)
        return func

    return register


def _version(value: bool) -> None:
    if value:
        typer.echo(f"handover {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars or notices on stderr."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
) -> None:
    _state["quiet"] = quiet
    _state["debug"] = debug


@command("slice", aliases=("slice-video",))
def slice_cmd(
    inputs: list[Path] = typer.Argument(..., metavar="VIDEO_OR_DIR", help="Video files, or folders of videos."),
    output: Path = typer.Option(
        ..., "--output", "-o", metavar="FRAMES_DIR", help="Frames go to FRAMES_DIR/<video>/, a manifest to frames.json."
    ),
    every: int = typer.Option(1, "--every", metavar="N", help="Keep frames 0, N, 2N, ... (the paper kept every 10th)."),
    fps: float | None = typer.Option(
        None, "--fps", metavar="F", help="Instead keep F frames per second of video time (not with --every)."
    ),
    start: float | None = typer.Option(None, "--start", metavar="S", help="Skip frames before S seconds."),
    end: float | None = typer.Option(None, "--end", metavar="S", help="Stop before S seconds."),
    fmt: str = typer.Option("jpg", "--format", metavar="jpg|png", help="Image format of the frames."),
    quality: int = typer.Option(95, "--quality", metavar="Q", help="JPEG quality, 1-100 (png is lossless)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Rewrite frames that are already there."),
) -> None:
    """Cut videos into frames (every Nth, or resampled by time) with a manifest.

    Re-running skips frames already written. Prints the manifest's path on stdout.
    """
    from handover_cli.stages.slice import MANIFEST_NAME, slice_videos

    slice_videos(
        inputs,
        output,
        every=every,
        fps=fps,
        start=start,
        end=end,
        fmt=fmt,
        quality=quality,
        overwrite=overwrite,
        reporter=reporter(),
    )
    typer.echo(output / MANIFEST_NAME)


# `--ray local`: a Ray started for the command and shut down after it (Ray's own name for that is no address).
LOCAL_RAY = "local"
# Perception options shared by `extract` and `predict`.
_DETECTOR = typer.Option("resnet50", "--detector", metavar="resnet50|mobilenet", help="Object detector.")
_DETECTOR_WEIGHTS = typer.Option(
    None, "--detector-weights", metavar="PATH", help="A fine-tuned detector checkpoint instead of COCO's."
)
_OBJECT_SCORE = typer.Option(0.85, "--object-score", metavar="S", help="Keep objects scoring at least S.")
_PERSON_SCORE = typer.Option(0.85, "--person-score", metavar="S", help="Keep people scoring at least S.")
_FACE_PROB = typer.Option(0.95, "--face-prob", metavar="P", help="Keep faces with MTCNN probability >= P.")
_HEADPOSE_WEIGHTS = typer.Option(
    None, "--headpose-weights", metavar="PATH", help="Hopenet checkpoint (else $HANDOVER_HOPENET_WEIGHTS / cache)."
)
_PERCEPTION_DEVICE = typer.Option(
    "auto", "--device", metavar="auto|cpu|cuda[:N]|mps", help="auto: cuda, then mps, then cpu."
)
_PRECISION = typer.Option(
    "auto", "--precision", metavar="auto|fp32|bf16|fp16", help="auto: fp16 on CUDA, bf16 on AMX CPUs, else fp32."
)
_FRAMES_PER_CALL = typer.Option(4, "--batch-size", metavar="N", help="Frames per model call.")
_WORKERS = typer.Option(2, "--workers", metavar="N", help="Threads decoding frames ahead (0: inline).")
_MIN_SIZE = typer.Option(None, "--min-size", metavar="PX", help="Detector input's shorter side (800).")
_MAX_SIZE = typer.Option(None, "--max-size", metavar="PX", help="Detector input's longest side (1333).")
_EVERY = typer.Option(1, "--every", metavar="N", help="Video inputs: keep frames 0, N, 2N, ...")
_FPS = typer.Option(None, "--fps", metavar="F", help="Video inputs: keep F frames per second.")
_START = typer.Option(None, "--start", metavar="S", help="Video inputs: skip frames before S s.")
_END = typer.Option(None, "--end", metavar="S", help="Video inputs: stop before S seconds.")


@command("extract", aliases=("extract-features",))
def extract_cmd(
    inputs: list[Path] = typer.Argument(
        ..., metavar="INPUT...", help="Frames folders (with or without frames.json), image files or videos."
    ),
    output: Path = typer.Option(..., "--output", "-o", metavar="FEATS_JSON", help="The feature store to write."),
    detector: str = _DETECTOR,
    detector_weights: Path | None = _DETECTOR_WEIGHTS,
    object_class: list[str] = typer.Option(
        ["apple"], "--object-class", metavar="NAME", help="Object class, COCO name (repeatable; `any`: all but person)."
    ),
    object_score: float = _OBJECT_SCORE,
    person_score: float = _PERSON_SCORE,
    face_prob: float = _FACE_PROB,
    headpose_weights: Path | None = _HEADPOSE_WEIGHTS,
    device: str = _PERCEPTION_DEVICE,
    precision: str = _PRECISION,
    batch_size: int = _FRAMES_PER_CALL,
    workers: int = _WORKERS,
    min_size: int | None = _MIN_SIZE,
    max_size: int | None = _MAX_SIZE,
    every: int = _EVERY,
    fps: float | None = _FPS,
    start: float | None = _START,
    end: float | None = _END,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the store and discard an interrupted run."),
    shard: str | None = typer.Option(
        None, "--shard", metavar="K/N", help="Only the Kth of N parts of the frames, by key (see `handover merge`)."
    ),
    ray: str | None = typer.Option(
        None,
        "--ray",
        metavar="local|auto|ADDRESS",
        help="Run the models on Ray workers: `local`, a Ray started for this command; `auto`, the running cluster.",
    ),
    ray_workers: int | None = typer.Option(
        None, "--ray-workers", metavar="N", help="Ray actors (default: one per GPU, else one per node)."
    ),
    ray_gpus_per_worker: float | None = typer.Option(
        None, "--ray-gpus-per-worker", metavar="G", help="GPUs per Ray actor (default: 1 with GPUs, else 0)."
    ),
) -> None:
    """Run object, body-keypoint and head-pose detection on frames into a feature store.

    Resumable: re-running the same command after an interruption continues where it stopped.
    Prints a one-line JSON summary on stdout.
    """
    from handover_cli.stages.extract import extract, extract_config

    config = extract_config(
        detector=detector, detector_weights=detector_weights, object_classes=object_class, object_score=object_score,
        person_score=person_score, face_prob=face_prob, headpose_weights=headpose_weights, device=device,
        precision=precision, batch_size=batch_size, workers=workers, min_size=min_size, max_size=max_size,
        every=every, fps=fps, start=start, end=end, shard=shard,
    )  # fmt: skip
    if ray is None:
        summary = extract(inputs, output, config, overwrite=overwrite, reporter=reporter())
    else:
        from handover_cli.stages.extract_ray import RayOptions, extract_on_ray

        options = RayOptions(
            address=None if ray == LOCAL_RAY else ray, workers=ray_workers, gpus_per_worker=ray_gpus_per_worker
        )
        summary = extract_on_ray(inputs, output, config, options, overwrite=overwrite, reporter=reporter())
    typer.echo(summary.model_dump_json())


@command("merge")
def merge_cmd(
    stores: list[Path] = typer.Argument(..., metavar="FEATS_JSON...", help="Feature stores, e.g. the shards of a run."),
    output: Path = typer.Option(..., "--output", "-o", metavar="ALL_JSON", help="The merged store to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace ALL_JSON if it exists."),
) -> None:
    """Merge feature stores of one extract run (e.g. its --shard K/N parts) into one, in the run's frame order.

    Refuses stores made with other models, weights, settings or object classes, and a frame two stores
    disagree on; labels are kept. Prints a one-line JSON summary on stdout.
    """
    from handover_cli.stages.merge import merge_stores

    summary = merge_stores(stores, output, overwrite=overwrite, reporter=reporter())
    typer.echo(summary.model_dump_json())


@command("label")
def label_cmd(
    target: Path = typer.Argument(..., metavar="FEATS_OR_FRAMES_DIR", help="A feature store, or a frames folder."),
    csv_path: Path | None = typer.Option(
        None, "--csv", metavar="FILE", help="Rows `frame,label` (frame: key or file name) or `video,frame,label`."
    ),
    video: list[str] = typer.Option([], "--video", metavar="NAME=0|1|u", help="Label a whole video (repeatable)."),
    ranges: list[str] = typer.Option(
        [], "--ranges", metavar="NAME:START-END=0|1|u", help="Label frame indices START..END, inclusive (repeatable)."
    ),
    clear: bool = typer.Option(False, "--clear", help="Unset every label first (with other sources: replace all)."),
    source: Path | None = typer.Option(
        None, "--from", metavar="OTHER", help="Copy labels by frame key from a store, a labels.json or a frames folder."
    ),
    partial: bool = typer.Option(False, "--partial", help="Apply the valid rows and report the rest."),
    summary: bool = typer.Option(False, "--summary", help="Counts per video and class (JSON on stdout, table stderr)."),
    output: Path | None = typer.Option(
        None, "--output", "-o", metavar="NEW_JSON", help="Write the labelled store here (needed for a legacy file)."
    ),
    frames: Path | None = typer.Option(
        None, "--frames", metavar="DIR", help="Where the images are, when the store does not say (legacy stores)."
    ),
    user: str | None = typer.Option(None, "--user", metavar="NAME", help="Who the audit trail names (default: login)."),
    serve: bool = typer.Option(False, "--serve", help="Label in the browser: prints the page's URL on stdout."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address the labeller listens on."),
    port: int = typer.Option(8000, "--port", metavar="P", help="Port of the labeller (0 picks a free one)."),
) -> None:
    """Set handover labels on a feature store: from a CSV, by video or range, or in a browser.

    Frames are matched by key (video/frame), never by position; nothing is written unless every row applies
    (see --partial). Every change is also recorded in labels.json beside the store.
    """
    from handover_cli.stages.label import label

    outcome = label(
        target, csv_path=csv_path, videos=video, ranges=ranges, clear=clear, source=source, partial=partial,
        summary=summary, output=output, frames=frames, user=user, serve=serve, host=host, port=port,
        announce=typer.echo, reporter=reporter(),
    )  # fmt: skip
    if outcome is not None and outcome.stdout() is not None:
        typer.echo(outcome.stdout())


# Training options shared by `train` and `eval`; None means "the preset's value".
_PRESET = typer.Option(
    "default", "--preset", metavar="default|paper", help="MLP recipe; paper = the authors' (and --method mlp)."
)
_HIDDEN = typer.Option(None, "--hidden", metavar="N,N,...", help="MLP hidden sizes (default 256,128; paper 512-...).")
_LR = typer.Option(None, "--lr", metavar="LR", help="MLP Adam learning rate (default 2e-3; paper 1e-6).")
_EPOCHS = typer.Option(None, "--epochs", metavar="N", help="MLP epochs (default 120; paper 500 relative, 100 abs.).")
_BATCH = typer.Option(None, "--batch-size", metavar="N", help="MLP frames per step (default 128; paper 64).")
_DECAY = typer.Option(None, "--weight-decay", metavar="W", help="MLP Adam weight decay (default 0).")
_PATIENCE = typer.Option(None, "--patience", metavar="N", help="MLP early-stopping patience (default 0: none).")
_VAL = typer.Option(None, "--val-fraction", metavar="F", help="Training part held out for early stopping (0).")
_CONTEXT = typer.Option(
    None, "--context", metavar="K", help="Add the mean and delta of each input over the K previous frames of its video."
)
_WITHOUT = typer.Option(
    [], "--without", metavar="|".join(catalog.MODULES), help="Leave out one module's feature columns (repeatable)."
)
_AUGMENT = typer.Option(
    [], "--augment", metavar="mirror", help="Train on mirrored copies too (the other hand, the mirrored room)."
)
_RULE = typer.Option(
    None, "--no-object-rule/--no-no-object-rule", help="No detected object => not a handover (default: on)."
)
_DEVICE = typer.Option(
    None, "--device", metavar="auto|cpu|cuda[:N]|mps", help="Where it trains (MLP: cpu; image baselines: auto)."
)
_IMAGE_OPTION = typer.Option(
    [], "--image-option", metavar="NAME=VALUE", help="Image baselines' settings, repeatable (see the README)."
)
_NO_PRETRAINED = typer.Option(False, "--no-pretrained", help="Image baselines: from scratch, not ImageNet weights.")


def _image_extra(options: list[str], no_pretrained: bool) -> dict | None:
    from handover_cli.learning.image_methods import parse_image_options

    return parse_image_options([*options, *(["pretrained=false"] if no_pretrained else [])]) or None


_REPRESENTATION_HELP = "Feature representation: " + catalog.listing(catalog.REPRESENTATIONS) + "."
_METHOD_HELP = "Classifier: " + catalog.listing(catalog.METHODS) + "."


@command("train", aliases=("train-mlp",))
def train_cmd(
    feats: Path = typer.Argument(..., metavar="FEATS_JSON", help="A labelled feature store (legacy layout too)."),
    output: Path = typer.Option(..., "--output", "-o", metavar="RUN_DIR", help="model.pt, config.json, ... go here."),
    representation: str = typer.Option(
        catalog.DEFAULT_REPRESENTATION, "--representation", "-r", metavar="NAME", help=_REPRESENTATION_HELP
    ),
    method: str | None = typer.Option(None, "--method", metavar="NAME", help=_METHOD_HELP),
    preset: str = _PRESET,
    hidden: str | None = _HIDDEN,
    lr: float | None = _LR,
    epochs: int | None = _EPOCHS,
    batch_size: int | None = _BATCH,
    weight_decay: float | None = _DECAY,
    patience: int | None = _PATIENCE,
    val_fraction: float | None = _VAL,
    no_object_rule: bool | None = _RULE,
    seed: int = typer.Option(0, "--seed", help="Seed of the weights, shuffling and validation part."),
    val_split_by: str | None = typer.Option(
        None, "--val-split-by", metavar="frame|video", help="Early-stopping part: random frames (default) or videos."
    ),
    device: str | None = _DEVICE,
    image_option: list[str] = _IMAGE_OPTION,
    no_pretrained: bool = _NO_PRETRAINED,
    context: int | None = _CONTEXT,
    without: list[str] = _WITHOUT,
    augment: list[str] = _AUGMENT,
) -> None:
    """Train the handover classifier on a labelled feature store.

    Writes RUN_DIR/model.pt, config.json, metrics.json (training and validation scores) and curves.png.
    """
    from handover_cli.learning.features import get_representation
    from handover_cli.learning.presets import make_config, parse_hidden
    from handover_cli.stages.train import train

    config = make_config(
        preset, get_representation(representation).name, method, hidden=parse_hidden(hidden), lr=lr, epochs=epochs,
        batch_size=batch_size, weight_decay=weight_decay, patience=patience, val_fraction=val_fraction,
        no_object_rule=no_object_rule, seed=seed, device=device, extra=_image_extra(image_option, no_pretrained),
        val_split_by=val_split_by, context=context, without=without or None, augment=augment or None,
    )  # fmt: skip
    train(feats, output, config, reporter())


@command("eval", aliases=("evaluate",))
def eval_cmd(
    feats: Path = typer.Argument(..., metavar="FEATS_JSON", help="A labelled feature store (legacy layout too)."),
    output: Path = typer.Option(..., "--output", "-o", metavar="RUN_DIR", help="splits.json, metrics.json, ... here."),
    splits: str = typer.Option(
        "5", "--splits", metavar="N|loo", help="Number of splits (folds by video); loo: leave one video out."
    ),
    split_by: str | None = typer.Option(
        None,
        "--split-by",
        metavar="frame|video|paper|both",
        help="frame: random 80/20, balanced test set (default); video: whole videos held out; paper: the authors' "
        "split (each class of video 80/20); both: frame and video.",
    ),
    representation: list[str] = typer.Option(
        [catalog.DEFAULT_REPRESENTATION], "--representation", "-r", metavar="NAME[,NAME]|all", help=_REPRESENTATION_HELP
    ),
    method: list[str] = typer.Option([], "--method", metavar="NAME[,NAME]|all", help=_METHOD_HELP),
    preset: str = _PRESET,
    seed: int = typer.Option(0, "--seed", help="Seed of the splits and of every fit."),
    splits_file: Path | None = typer.Option(
        None, "--splits-file", metavar="SPLITS_JSON", help="Reuse the splits a previous eval saved."
    ),
    test_fraction: float = typer.Option(0.2, "--test-fraction", metavar="F", help="By frame: test share (0.2)."),
    hidden: str | None = _HIDDEN,
    lr: float | None = _LR,
    epochs: int | None = _EPOCHS,
    batch_size: int | None = _BATCH,
    weight_decay: float | None = _DECAY,
    patience: int | None = _PATIENCE,
    val_fraction: float | None = _VAL,
    no_object_rule: bool | None = _RULE,
    device: str | None = _DEVICE,
    image_option: list[str] = _IMAGE_OPTION,
    no_pretrained: bool = _NO_PRETRAINED,
    context: int | None = _CONTEXT,
    without: list[str] = _WITHOUT,
    augment: list[str] = _AUGMENT,
) -> None:
    """Evaluate representations and methods over repeated, saved train/test splits.

    Writes RUN_DIR/splits.json, metrics.json, roc.png and confusion.png (with --split-by both: one set in
    RUN_DIR/frame/ and one in RUN_DIR/video/) and prints mean ± std over the splits on stderr. Every result is
    scored twice: rule (a frame without a detected object counts as label 0, the paper's) and stored (the
    stored label, end to end).
    """
    from handover_cli.learning.presets import parse_hidden
    from handover_cli.stages.evaluate import evaluate

    overrides = dict(
        hidden=parse_hidden(hidden), lr=lr, epochs=epochs, batch_size=batch_size, weight_decay=weight_decay,
        patience=patience, val_fraction=val_fraction, no_object_rule=no_object_rule, device=device,
        extra=_image_extra(image_option, no_pretrained), context=context, without=without or None,
        augment=augment or None,
    )  # fmt: skip
    evaluate(
        feats, output, representations=representation, methods=method, split_by=split_by, n_splits=splits, seed=seed,
        test_fraction=test_fraction, preset=preset, overrides=overrides, splits_file=splits_file, reporter=reporter(),
    )  # fmt: skip


@command("predict")
def predict_cmd(
    inputs: list[Path] = typer.Argument(
        ..., metavar="INPUT...", help="Images, frames folders, videos or feature stores (feats.json, legacy too)."
    ),
    model: Path = typer.Option(..., "--model", "-m", metavar="RUN_DIR", help="A run folder `handover train` wrote."),
    output: Path | None = typer.Option(
        None, "--output", "-o", metavar="FILE", help="Write the JSON lines to FILE (atomically) instead of stdout."
    ),
    annotate: Path | None = typer.Option(
        None, "--annotate", metavar="DIR", help="Draw detections and decisions: DIR/<video>_<frame>.jpg or <video>.mp4."
    ),
    smooth: str = typer.Option("none", "--smooth", metavar="none|ema|hysteresis", help="Per-video smoothing."),
    ema_alpha: float = typer.Option(0.5, "--ema-alpha", metavar="A", help="ema: weight of the newest frame."),
    on: float = typer.Option(0.6, "--on", metavar="P", help="hysteresis: turn on at probability >= P ..."),
    off: float = typer.Option(0.4, "--off", metavar="P", help="hysteresis: ... and off below P ..."),
    min_frames: int = typer.Option(3, "--min-frames", metavar="N", help="hysteresis: ... for N frames in a row."),
    events: bool | None = typer.Option(
        None, "--events/--no-events", help="Onset event lines (default: for videos, and whenever --smooth is set)."
    ),
    features: bool = typer.Option(True, "--features/--no-features", help="Include each frame's feature values."),
    detector: str = _DETECTOR,
    detector_weights: Path | None = _DETECTOR_WEIGHTS,
    object_class: list[str] | None = typer.Option(
        None, "--object-class", metavar="NAME", help="Object class (repeatable; default: the model's, else apple)."
    ),
    object_score: float = _OBJECT_SCORE,
    person_score: float = _PERSON_SCORE,
    face_prob: float = _FACE_PROB,
    headpose_weights: Path | None = _HEADPOSE_WEIGHTS,
    device: str = _PERCEPTION_DEVICE,
    precision: str = _PRECISION,
    batch_size: int = _FRAMES_PER_CALL,
    workers: int = _WORKERS,
    min_size: int | None = _MIN_SIZE,
    max_size: int | None = _MAX_SIZE,
    every: int = _EVERY,
    fps: float | None = _FPS,
    start: float | None = _START,
    end: float | None = _END,
) -> None:
    """Classify images, folders, videos or feature stores with a trained model.

    One JSON line per frame on stdout (or -o FILE); onset events as lines with an "event" field.
    Images and videos go through the same perception modules and options as `handover extract`.
    """
    from handover_cli.learning.temporal import SmoothingConfig
    from handover_cli.stages.extract import extract_config
    from handover_cli.stages.predict import PredictConfig, predict

    extraction = extract_config(
        detector=detector, detector_weights=detector_weights, object_score=object_score, person_score=person_score,
        face_prob=face_prob, headpose_weights=headpose_weights, device=device, precision=precision,
        batch_size=batch_size, workers=workers, min_size=min_size, max_size=max_size, every=every, fps=fps,
        start=start, end=end, **({"object_classes": object_class} if object_class else {}),
    )  # fmt: skip
    smoothing = SmoothingConfig(method=smooth, ema_alpha=ema_alpha, on=on, off=off, min_frames=min_frames)
    config = PredictConfig(
        model=model, output=output, annotate=annotate, smoothing=smoothing, events=events, features=features,
        extract=extraction,
    )  # fmt: skip
    predict(inputs, config, reporter=reporter())


@command("list", target=models_app)
def models_list_cmd(
    as_json: bool = typer.Option(False, "--json", help="JSON on stdout instead of TSV."),
    headpose_weights: Path | None = typer.Option(None, help="Hopenet file to check instead of the default lookup."),
) -> None:
    """Each model, its weight file, where it is looked up, and whether it is present.

    stdout: tab-separated `name role file size_mib status path` with a header line (or `--json`);
    a table for humans on stderr.
    """
    from handover_cli.perception import list_models

    typer.echo(list_models(as_json, headpose_weights, reporter()), nl=False)


@command("fetch", target=models_app)
def models_fetch_cmd(
    names: list[str] = typer.Argument(None, help="Models to fetch (see `handover models list`); default: all missing."),
    url: str | None = typer.Option(None, help="Where to download hopenet from (default: the official release)."),
    headpose_weights: Path | None = typer.Option(None, help="Where to save hopenet instead of the default lookup."),
) -> None:
    """Download weights into torch's hub cache (needs the network). Prints each file fetched on stdout."""
    from handover_cli.perception import fetch_models

    for path in fetch_models(names or [], url, headpose_weights, reporter()):
        typer.echo(str(path))


_DATASETS_ROOT = typer.Option(
    Path("datasets"), "--root", metavar="DIR", help="Datasets live in DIR/<name>/ (default: ./datasets)."
)


@command("list", target=datasets_app)
def datasets_list_cmd(
    as_json: bool = typer.Option(False, "--json", help="JSON on stdout instead of TSV."),
    root: Path = _DATASETS_ROOT,
) -> None:
    """Each known dataset, where it goes, and whether it is present (sha256 checked).

    stdout: tab-separated `name file size_bytes sha256 status path url description` with a header line
    (or `--json`); status is present, missing or mismatch. A table for humans on stderr.
    """
    from handover_cli.datasets import list_datasets

    typer.echo(list_datasets(as_json, root, reporter()), nl=False)


@command("fetch", target=datasets_app)
def datasets_fetch_cmd(
    name: str = typer.Argument(..., metavar="NAME", help="A dataset `handover datasets list` names, e.g. kwan2020."),
    root: Path = _DATASETS_ROOT,
    url: str | None = typer.Option(None, "--url", metavar="URL", help="A mirror; the pinned sha256 still applies."),
) -> None:
    """Download a dataset to DIR/<name>/ (needs the network), checked against its pinned sha256.

    A file already there is checked and kept; one with another hash is refused, never overwritten.
    Prints the file's path on stdout.
    """
    from handover_cli.datasets import fetch

    typer.echo(str(fetch(name, root, url, reporter=reporter()).path))


@command("render-skeleton")
def render_skeleton_cmd(
    feats: Path = typer.Argument(..., help="Feature store (feats.json)."),
    output: Path = typer.Option(..., "--output", "-o", help="Folder for the PNGs: <video>/<frame>.png."),
    size: int = typer.Option(224, "--size", help="Image side in pixels."),
    source_size: str | None = typer.Option(
        None, "--source-size", help="WIDTHxHEIGHT of the frames, for legacy stores whose records lack it."
    ),
) -> None:
    """Draw each frame's skeleton, object box and head direction on black (the skeleton baseline's input)."""
    from handover_cli.stages.render_skeleton import parse_source_size, render_skeleton_images

    render_skeleton_images(feats, output, size, parse_source_size(source_size), reporter())


@command("finetune-detector")
def finetune_detector_cmd(
    coco: Path = typer.Option(..., "--coco", help="COCO-format annotation file (e.g. instances_train2017.json)."),
    images: Path = typer.Option(..., "--images", help="Folder holding its images."),
    category: list[str] = typer.Option(..., "--category", help="COCO category name to detect; repeat for several."),
    output: Path = typer.Option(..., "--output", "-o", help="Run folder: detector.pt, config.json, metrics.json."),
    arch: str = typer.Option("resnet50", "--arch", help="resnet50 (fasterrcnn_resnet50_fpn_v2) or mobilenet."),
    iterations: int = typer.Option(6000, "--iterations", help="Training iterations (the paper: 6000)."),
    batch_size: int = typer.Option(2, "--batch-size", help="Images per iteration (the paper: 2)."),
    lr: float = typer.Option(1e-4, "--lr", help="SGD learning rate (the paper: 1e-4)."),
    val_fraction: float = typer.Option(0.2, "--val-fraction", help="Images held out for the box AP."),
    min_size: int = typer.Option(800, "--min-size", help="Shorter side the detector resizes images to."),
    max_size: int = typer.Option(1333, "--max-size", help="Longest side the detector resizes images to."),
    rois_per_image: int = typer.Option(512, "--rois-per-image", help="Proposals per image in the box head's loss."),
    from_scratch: bool = typer.Option(False, "--from-scratch", help="Random initialisation, no COCO weights."),
    device: str = typer.Option("auto", "--device", metavar="auto|cpu|cuda[:N]|mps", help="auto: cuda, mps, cpu."),
    seed: int = typer.Option(0, "--seed", help="Seed of the held-out split, shuffling and flips."),
) -> None:
    """Fine-tune the Faster R-CNN object detector on a COCO-format subset."""
    from handover_cli.stages.finetune_detector import finetune_config, finetune_detector, parse_arch

    config = finetune_config(
        coco=str(coco),
        images=str(images),
        categories=category,
        arch=parse_arch(arch),
        iterations=iterations,
        batch_size=batch_size,
        lr=lr,
        val_fraction=val_fraction,
        min_size=min_size,
        max_size=max_size,
        rois_per_image=rois_per_image,
        from_scratch=from_scratch,
        device=device,
        seed=seed,
    )
    finetune_detector(config, output, reporter())
