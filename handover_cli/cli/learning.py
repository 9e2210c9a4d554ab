"""`train`, `eval` and `predict`: the classifier fitted, scored over splits, and applied to new frames or a
live stream."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import options
from handover_cli.cli.main import command, reporter
from handover_cli.learning import catalog


def _image_extra(settings: list[str], no_pretrained: bool) -> dict | None:
    from handover_cli.learning.image_settings import parse_image_options

    return parse_image_options([*settings, *(["pretrained=false"] if no_pretrained else [])]) or None


_REPRESENTATION_HELP = "Feature representation: " + catalog.listing(catalog.REPRESENTATIONS) + "."
_METHOD_HELP = "Classifier: " + catalog.listing(catalog.METHODS) + "."


@command("train", aliases=("train-mlp",))
def train_cmd(
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="A labelled feature store (legacy layout too).")],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="RUN_DIR", help="model.pt, config.json, ... go here.")
    ],
    representation: Annotated[
        str, typer.Option("--representation", "-r", metavar="NAME", help=_REPRESENTATION_HELP)
    ] = catalog.DEFAULT_REPRESENTATION,
    method: Annotated[str | None, typer.Option("--method", metavar="NAME", help=_METHOD_HELP)] = None,
    preset: options.Preset = "default",
    hidden: options.Hidden = None,
    lr: options.LearningRate = None,
    epochs: options.Epochs = None,
    batch_size: options.MlpBatchSize = None,
    weight_decay: options.WeightDecay = None,
    patience: options.Patience = None,
    val_fraction: options.ValFraction = None,
    no_object_rule: options.NoObjectRule = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the weights, shuffling and validation part.")] = 0,
    val_split_by: Annotated[
        str | None,
        typer.Option(
            "--val-split-by", metavar="frame|video", help="Early-stopping part: random frames (default) or videos."
        ),
    ] = None,
    device: options.TrainDevice = None,
    image_option: options.ImageOption = (),
    no_pretrained: options.NoPretrained = False,
    context: options.Context = None,
    window: options.Window = None,
    without: options.Without = (),
    augment: options.Augment = (),
) -> None:
    """Train the handover classifier on a labelled feature store.

    Writes RUN_DIR/model.pt, config.json, metrics.json (training and validation scores) and curves.png.
    """
    from handover_cli.learning.features import get_representation
    from handover_cli.learning.presets import make_config, parse_hidden, parse_window
    from handover_cli.stages.train import train

    config = make_config(
        preset, get_representation(representation).name, method, hidden=parse_hidden(hidden), lr=lr, epochs=epochs,
        batch_size=batch_size, weight_decay=weight_decay, patience=patience, val_fraction=val_fraction,
        no_object_rule=no_object_rule, seed=seed, device=device, extra=_image_extra(image_option, no_pretrained),
        val_split_by=val_split_by, context=context, without=without or None, augment=augment or None,
        window=parse_window(window),
    )  # fmt: skip
    train(feats, output, config, reporter())


@command("eval", aliases=("evaluate",))
def eval_cmd(
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="A labelled feature store (legacy layout too).")],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="RUN_DIR", help="splits.json, metrics.json, ... here.")
    ],
    splits: Annotated[
        str,
        typer.Option("--splits", metavar="N|loo", help="Number of splits (folds by video); loo: leave one video out."),
    ] = "5",
    split_by: Annotated[
        str | None,
        typer.Option(
            "--split-by",
            metavar="frame|video|paper|both",
            help="frame: random 80/20, balanced test set (default); video: whole videos held out; paper: the authors' "
            "split (each class of video 80/20); both: frame and video.",
        ),
    ] = None,
    representation: Annotated[
        list[str], typer.Option("--representation", "-r", metavar="NAME[,NAME]|all", help=_REPRESENTATION_HELP)
    ] = (catalog.DEFAULT_REPRESENTATION,),
    method: Annotated[list[str], typer.Option("--method", metavar="NAME[,NAME]|all", help=_METHOD_HELP)] = (),
    preset: options.Preset = "default",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the splits and of every fit.")] = 0,
    splits_file: Annotated[
        Path | None,
        typer.Option("--splits-file", metavar="SPLITS_JSON", help="Reuse the splits a previous eval saved."),
    ] = None,
    test_fraction: Annotated[
        float, typer.Option("--test-fraction", metavar="F", help="By frame: test share (0.2).")
    ] = 0.2,
    hidden: options.Hidden = None,
    lr: options.LearningRate = None,
    epochs: options.Epochs = None,
    batch_size: options.MlpBatchSize = None,
    weight_decay: options.WeightDecay = None,
    patience: options.Patience = None,
    val_fraction: options.ValFraction = None,
    no_object_rule: options.NoObjectRule = None,
    device: options.TrainDevice = None,
    image_option: options.ImageOption = (),
    no_pretrained: options.NoPretrained = False,
    context: options.Context = None,
    window: options.Window = None,
    without: options.Without = (),
    augment: options.Augment = (),
) -> None:
    """Evaluate representations and methods over repeated, saved train/test splits.

    Writes RUN_DIR/splits.json, metrics.json, roc.png and confusion.png (with --split-by both: one set in
    RUN_DIR/frame/ and one in RUN_DIR/video/) and prints mean ± std over the splits on stderr. Every result is
    scored twice: rule (a frame without a detected object counts as label 0, the paper's) and stored (the
    stored label, end to end).
    """
    from handover_cli.learning.presets import parse_hidden, parse_window
    from handover_cli.stages.evaluate import evaluate

    overrides = dict(
        hidden=parse_hidden(hidden), lr=lr, epochs=epochs, batch_size=batch_size, weight_decay=weight_decay,
        patience=patience, val_fraction=val_fraction, no_object_rule=no_object_rule, device=device,
        extra=_image_extra(image_option, no_pretrained), context=context, without=without or None,
        augment=augment or None, window=parse_window(window),
    )  # fmt: skip
    evaluate(
        feats, output, representations=representation, methods=method, split_by=split_by, n_splits=splits, seed=seed,
        test_fraction=test_fraction, preset=preset, overrides=overrides, splits_file=splits_file, reporter=reporter(),
    )  # fmt: skip


@command("predict", flags={**options.PERCEPTION_FLAGS, "method": "--smooth", "preview_port": "--preview"})
def predict_cmd(
    ctx: typer.Context,
    inputs: Annotated[
        list[Path],
        typer.Argument(
            metavar="INPUT...", help="Images, frames folders, videos or feature stores (feats.json, legacy too)."
        ),
    ] = None,
    model: Annotated[
        Path, typer.Option("--model", "-m", metavar="RUN_DIR", help="A run folder `handover train` wrote.")
    ] = ...,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", "-o", metavar="FILE", help="Write the JSON lines to FILE (atomically) instead of stdout."
        ),
    ] = None,
    annotate: Annotated[
        Path | None,
        typer.Option(
            "--annotate", metavar="DIR", help="Draw detections and decisions: DIR/<video>_<frame>.jpg or <video>.mp4."
        ),
    ] = None,
    smooth: Annotated[
        str, typer.Option("--smooth", metavar="none|ema|hysteresis", help="Per-video smoothing.")
    ] = "none",
    ema_alpha: Annotated[
        float, typer.Option("--ema-alpha", metavar="A", help="ema: weight of the newest frame.")
    ] = 0.5,
    on: Annotated[float, typer.Option("--on", metavar="P", help="hysteresis: turn on at probability >= P ...")] = 0.6,
    off: Annotated[float, typer.Option("--off", metavar="P", help="hysteresis: ... and off below P ...")] = 0.4,
    min_frames: Annotated[
        int, typer.Option("--min-frames", metavar="N", help="hysteresis: ... for N frames in a row.")
    ] = 3,
    events: Annotated[
        bool | None,
        typer.Option(
            "--events/--no-events", help="Onset event lines (default: for videos, and whenever --smooth is set)."
        ),
    ] = None,
    features: Annotated[
        bool, typer.Option("--features/--no-features", help="Include each frame's feature values.")
    ] = True,
    detector: options.Detector = "resnet50",
    detector_weights: options.DetectorWeights = None,
    object_class: Annotated[
        list[str] | None,
        typer.Option(
            "--object-class", metavar="NAME", help="Object class (repeatable; default: the model's, else apple)."
        ),
    ] = None,
    object_score: options.ObjectScore = 0.85,
    person_score: options.PersonScore = 0.85,
    face_prob: options.FaceProb = 0.95,
    headpose_weights: options.HeadposeWeights = None,
    device: options.PerceptionDevice = "auto",
    precision: options.Precision = "auto",
    batch_size: options.FramesPerCall = 4,
    workers: options.Workers = 2,
    min_size: options.MinSize = None,
    max_size: options.MaxSize = None,
    every: options.VideoEvery = 1,
    fps: options.VideoFps = None,
    start: options.VideoStart = None,
    end: options.VideoEnd = None,
    camera: Annotated[
        int | None, typer.Option("--camera", metavar="N", help="Live: the local camera N (OpenCV).")
    ] = None,
    source: Annotated[
        str | None,
        typer.Option("--source", metavar="URL", help="Live: an RTSP/HTTP stream, or a video file (see --realtime)."),
    ] = None,
    realtime: Annotated[
        bool, typer.Option("--realtime", help="Live: play a --source file at its own frame rate.")
    ] = False,
    max_latency: Annotated[
        float | None,
        typer.Option("--max-latency", metavar="S", help="Live: skip a frame older than S seconds when its turn comes."),
    ] = None,
    stall_timeout: Annotated[
        float, typer.Option("--stall-timeout", metavar="S", help="Live: fail when no frame arrives for S seconds.")
    ] = 5.0,
    events_only: Annotated[
        bool, typer.Option("--events-only", help="Live: print only handover_start/_end lines.")
    ] = False,
    preview: Annotated[
        int | None,
        typer.Option("--preview", metavar="PORT", help="Live: annotated frames as an MJPEG page on 127.0.0.1:PORT."),
    ] = None,
    profile: options.Profile = "accurate",
) -> None:
    """Classify images, folders, videos or feature stores with a trained model; or a live camera or stream.

    One JSON line per frame on stdout (or -o FILE); onset events as lines with an "event" field.
    Images and videos go through the same perception modules and options as `handover extract`.
    Live (--camera/--source): the newest frame is processed, each line carries captured_at, decided_at and
    latency_s; Ctrl-C stops with a summary.
    """
    from handover_cli.config import LiveOptions, SmoothingConfig, build
    from handover_cli.stages.extract_config import extract_config
    from handover_cli.stages.predict import PredictConfig, predict

    perception = dict(
        detector=detector, detector_weights=detector_weights, object_score=object_score, person_score=person_score,
        face_prob=face_prob, headpose_weights=headpose_weights, device=device, precision=precision,
        batch_size=batch_size, workers=workers, min_size=min_size, max_size=max_size, every=every, fps=fps,
        start=start, end=end, **({"object_classes": object_class} if object_class else {}),
    )  # fmt: skip
    from handover_cli.live.pipeline import check_live_options
    from handover_cli.perception.profiles import profile_options

    given = options.given_options(ctx)
    live = check_live_options(given)
    perception = profile_options(profile, perception, given)
    smoothing = build(SmoothingConfig, method=smooth, ema_alpha=ema_alpha, on=on, off=off, min_frames=min_frames)
    config = PredictConfig(
        model=model, output=output, annotate=annotate, smoothing=smoothing, events=events, features=features,
        extract=extract_config(**perception),
    )  # fmt: skip
    if not live:
        predict(inputs or [], config, reporter=reporter())
        return
    from handover_cli.live.pipeline import live_predict, source_opener

    live_options = build(
        LiveOptions, max_latency=max_latency, stall_timeout=stall_timeout, events_only=events_only, preview_port=preview
    )
    opener = source_opener(camera, source, realtime, inputs or [], annotate)
    live_predict(opener, config, live_options, reporter=reporter())
