"""`train`, `eval` and `predict`: the classifier fitted, scored over splits, and applied to new frames or a
live stream."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import options
from handover_cli.cli.main import command, reporter
from handover_cli.config import TrainConfig
from handover_cli.learning import catalog
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE


def _image_extra(settings: list[str], no_pretrained: bool) -> dict | None:
    from handover_cli.learning.image_settings import parse_image_options

    return parse_image_options([*settings, *(["pretrained=false"] if no_pretrained else [])]) or None


_REPRESENTATION_HELP = "Feature representation: " + catalog.listing(catalog.REPRESENTATIONS) + "."
_METHOD_HELP = "Classifier: " + catalog.listing(catalog.METHODS) + "."


def _smoothing(smooth: str | None, rule: dict, given: set[str], choices: tuple[str, ...]):
    """The decision rule the flags give: None without --smooth (the model's, or the default), "auto" (train and eval
    choose it), or a SmoothingConfig of --smooth and the rule's flags given."""
    from handover_cli.config import SmoothingConfig, build
    from handover_cli.errors import InputError

    if smooth is not None and smooth not in choices:
        names = [repr(choice) for choice in choices]
        raise InputError(f"--smooth {smooth!r}: must be {', '.join(names[:-1])} or {names[-1]}")
    shaping = {name: value for name, value in rule.items() if name in given}
    if smooth in (None, "auto"):
        if shaping:
            raise InputError(
                f"--{next(iter(shaping)).replace('_', '-')}: shapes a rule; give --smooth ema or hysteresis"
            )
        return smooth
    return build(SmoothingConfig, method=smooth, **shaping)


PREDICT_RULES = ("none", "ema", "hysteresis")
TRAIN_RULES = ("auto", *PREDICT_RULES)
RULE_FLAGS = ("ema_alpha", "ema_tau", "on", "off", "min_frames", "min_duration")


def _rule(values: dict) -> dict:
    """The rule-shaping flags' values among a command's parameters."""
    return {name: values[name] for name in RULE_FLAGS}


@command("train", aliases=("train-mlp",), flags={"smoothing": "--smooth"})
def train_cmd(
    ctx: typer.Context,
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="A labelled feature store (legacy layout too).")],
    output: Annotated[
        Path,
        typer.Option(
            "--output",
            "-o",
            metavar="RUN_DIR",
            help="model.pt, config.json, ... go here.",
        ),
    ],
    representation: Annotated[
        str, typer.Option("--representation", "-r", metavar="NAME", help=_REPRESENTATION_HELP)
    ] = TrainConfig.model_fields["representation"].default,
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
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            rich_help_panel=options.MODEL,
            metavar="N",
            help="Seed of the weights, shuffling and validation part.",
        ),
    ] = 0,
    val_split_by: Annotated[
        str | None,
        typer.Option(
            "--val-split-by",
            rich_help_panel=options.MODEL,
            metavar="frame|video",
            help="Early-stopping part: random frames (default) or videos.",
        ),
    ] = None,
    device: options.TrainDevice = None,
    image_option: options.ImageOption = (),
    no_pretrained: options.NoPretrained = False,
    context: options.Context = None,
    window: options.Window = None,
    without: options.Without = (),
    augment: options.Augment = (),
    smooth: options.TrainSmooth = None,
    ema_alpha: options.EmaAlpha = 0.5,
    ema_tau: options.EmaTau = None,
    on: options.On = 0.6,
    off: options.Off = 0.4,
    min_frames: options.MinFrames = 3,
    min_duration: options.MinDuration = None,
    frame_rate: options.FrameRate = DEFAULT_FRAME_RATE,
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
        smoothing=_smoothing(smooth, _rule(locals()), options.given_options(ctx), TRAIN_RULES),
    )  # fmt: skip
    train(feats, output, config, reporter(), frame_rate=frame_rate)


@command("eval", aliases=("evaluate",), flags={"smoothing": "--smooth"})
def eval_cmd(
    ctx: typer.Context,
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="A labelled feature store (legacy layout too).")],
    output: Annotated[
        Path,
        typer.Option(
            "--output",
            "-o",
            metavar="RUN_DIR",
            help="splits.json, metrics.json, ... here.",
        ),
    ],
    splits: Annotated[
        str,
        typer.Option("--splits", metavar="N|loo", help="Number of splits (folds by video); loo: leave one video out."),
    ] = "5",
    split_by: Annotated[
        str | None,
        typer.Option(
            "--split-by",
            metavar="frame|video|paper|both|stream",
            help="frame: random 80/20, balanced test set (default); video: whole videos held out; paper: the authors' "
            "split (each class of video 80/20); both: frame and video; stream: by video, then each fold's test "
            "videos spliced into streams and judged by onset delay and false starts, as predict decides.",
        ),
    ] = None,
    representation: Annotated[
        list[str], typer.Option("--representation", "-r", metavar="NAME[,NAME]|all", help=_REPRESENTATION_HELP)
    ] = (TrainConfig.model_fields["representation"].default,),
    method: Annotated[list[str], typer.Option("--method", metavar="NAME[,NAME]|all", help=_METHOD_HELP)] = (),
    preset: options.Preset = "default",
    seed: Annotated[
        int,
        typer.Option("--seed", rich_help_panel=options.MODEL, metavar="N", help="Seed of the splits and of every fit."),
    ] = 0,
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
    smooth: options.TrainSmooth = None,
    ema_alpha: options.EmaAlpha = 0.5,
    ema_tau: options.EmaTau = None,
    on: options.On = 0.6,
    off: options.Off = 0.4,
    min_frames: options.MinFrames = 3,
    min_duration: options.MinDuration = None,
    frame_rate: options.FrameRate = DEFAULT_FRAME_RATE,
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
        smoothing=_smoothing(smooth, _rule(locals()), options.given_options(ctx), TRAIN_RULES),
    )  # fmt: skip
    evaluate(
        feats, output, representations=representation, methods=method, split_by=split_by, n_splits=splits, seed=seed,
        test_fraction=test_fraction, preset=preset, overrides=overrides, splits_file=splits_file,
        frame_rate=frame_rate, reporter=reporter(),
    )  # fmt: skip


@command("predict", flags={**options.PERCEPTION_FLAGS, "method": "--smooth", "preview_port": "--preview"})
def predict_cmd(
    ctx: typer.Context,
    inputs: Annotated[
        list[Path],
        typer.Argument(
            metavar="INPUT", help="Images, frames folders, videos or feature stores (feats.json, legacy too)."
        ),
    ] = None,
    model: Annotated[
        Path, typer.Option("--model", "-m", metavar="RUN_DIR", help="A run folder `handover train` wrote.")
    ] = ...,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            rich_help_panel=options.OUTPUT,
            metavar="FILE",
            help="Write the JSON lines to FILE (atomically) instead of stdout.",
        ),
    ] = None,
    annotate: Annotated[
        Path | None,
        typer.Option(
            "--annotate",
            rich_help_panel=options.OUTPUT,
            metavar="DIR",
            help="Draw detections and decisions: DIR/<video>_<frame>.jpg or <video>.mp4.",
        ),
    ] = None,
    smooth: Annotated[
        str | None,
        typer.Option(
            "--smooth",
            rich_help_panel=options.DECISION,
            metavar="none|ema|hysteresis",
            help="Per-video decision rule (default: the model's).",
        ),
    ] = None,
    ema_alpha: options.EmaAlpha = 0.5,
    ema_tau: options.EmaTau = None,
    on: options.On = 0.6,
    off: options.Off = 0.4,
    min_frames: options.MinFrames = 3,
    min_duration: options.MinDuration = None,
    events: Annotated[
        bool | None,
        typer.Option(
            "--events/--no-events",
            rich_help_panel=options.OUTPUT,
            help="Onset event lines (default: for videos, and whenever --smooth is set).",
        ),
    ] = None,
    features: Annotated[
        bool,
        typer.Option(
            "--features/--no-features", rich_help_panel=options.OUTPUT, help="Include each frame's feature values."
        ),
    ] = True,
    detector: options.Detector = "resnet50",
    detector_weights: options.DetectorWeights = None,
    object_class: Annotated[
        list[str] | None,
        typer.Option(
            "--object-class",
            rich_help_panel=options.PERCEPTION,
            metavar="NAME",
            help="Object class (repeatable; default: the model's, else apple).",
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
        int | None,
        typer.Option("--camera", rich_help_panel=options.LIVE, metavar="N", help="Live: the local camera N (OpenCV)."),
    ] = None,
    source: Annotated[
        str | None,
        typer.Option(
            "--source",
            rich_help_panel=options.LIVE,
            metavar="URL",
            help="Live: an RTSP/HTTP stream, or a video file (see --realtime).",
        ),
    ] = None,
    realtime: Annotated[
        bool,
        typer.Option(
            "--realtime", rich_help_panel=options.LIVE, help="Live: play a --source file at its own frame rate."
        ),
    ] = False,
    max_latency: Annotated[
        float | None,
        typer.Option(
            "--max-latency",
            rich_help_panel=options.LIVE,
            metavar="S",
            help="Live: skip a frame older than S seconds when its turn comes.",
        ),
    ] = None,
    stall_timeout: Annotated[
        float,
        typer.Option(
            "--stall-timeout",
            rich_help_panel=options.LIVE,
            metavar="S",
            help="Live: fail when no frame arrives for S seconds.",
        ),
    ] = 5.0,
    events_only: Annotated[
        bool,
        typer.Option("--events-only", rich_help_panel=options.LIVE, help="Live: print only handover_start/_end lines."),
    ] = False,
    preview: Annotated[
        int | None,
        typer.Option(
            "--preview",
            rich_help_panel=options.LIVE,
            metavar="PORT",
            help="Live: annotated frames as an MJPEG page on 127.0.0.1:PORT.",
        ),
    ] = None,
    profile: options.Profile = "accurate",
    frame_rate: options.FrameRate = DEFAULT_FRAME_RATE,
) -> None:
    """Classify images, folders, videos or feature stores with a trained model; or a live camera or stream.

    One JSON line per frame on stdout (or -o FILE); onset events as lines with an "event" field.
    Images and videos go through the same perception modules and options as `handover extract`.
    Live (--camera/--source): the newest frame is processed, each line carries captured_at, decided_at and
    latency_s; Ctrl-C stops with a summary.
    """
    from handover_cli.config import LiveOptions, build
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
    smoothing = _smoothing(smooth, _rule(locals()), given, PREDICT_RULES)
    config = PredictConfig(
        model=model, output=output, annotate=annotate, smoothing=smoothing, events=events, features=features,
        extract=extract_config(**perception), frame_rate=frame_rate,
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
