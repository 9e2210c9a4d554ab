"""`train`, `eval` and `predict`: the classifier fitted, scored over splits, and applied to new frames or a
live stream. Their option groups (perception, training, the rule's shape, live) are declared once, in `options`."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli import options, signatures
from handover_cli.cli.main import command, progress, retired
from handover_cli.config import (
    HARD_NEGATIVE_WEIGHT,
    MAX_HARD_NEGATIVE_WEIGHT,
    EvalConfig,
    EvalOptions,
    PredictConfig,
    TrainConfig,
)
from handover_cli.learning import choices
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE

_REPRESENTATION_HELP = (
    "Feature representation: "
    + choices.listing(choices.REPRESENTATIONS)
    + "; each takes extras of --profile realtime stores: NAME+"
    + "+".join(choices.EXTRAS)
    + "."
)
_METHOD_HELP = "Classifier: " + choices.listing(choices.METHODS) + "."
PREDICT_RULES = ("none", "ema", "hysteresis")
TRAIN_RULES = ("auto", *PREDICT_RULES)


def _smoothing(smoothing: str | None, rule: dict, given: set[str], choices: tuple[str, ...]):
    """The decision rule the flags give (`config.decision_rule`): None without --smoothing (the model's, or the
    default), "auto" (train and eval choose it), or a SmoothingConfig of --smoothing and the rule's flags given."""
    from handover_cli.config import UnshapedRule, decision_rule
    from handover_cli.errors import ConfigError, InputError

    if smoothing is not None and smoothing not in choices:
        names = [repr(choice) for choice in choices]
        raise InputError(f"--smoothing {smoothing!r}: must be {', '.join(names[:-1])} or {names[-1]}")
    shaping = {name: value for name, value in rule.items() if name in given}
    try:
        return decision_rule(smoothing, shaping, auto="auto" in choices)
    except UnshapedRule as err:
        raise ConfigError(err.field, "shapes a rule; give --smoothing ema or hysteresis") from None


def _training(training: dict, rule: dict, given: set[str]) -> dict:
    """The training group's values as TrainConfig fields (None: not given)."""
    from handover_cli.config import parse_window
    from handover_cli.learning.image_settings import image_extra
    from handover_cli.learning.option_values import parse_hidden

    values = dict(training)
    extra = image_extra(values.pop("image_option"), values.pop("no_pretrained"))
    return {
        **values,
        "hidden": parse_hidden(values["hidden"]),
        "extra": extra or None,
        "without": values["without"] or None,
        "augment": values["augment"] or None,
        "window": None if values["window"] is None else parse_window(values["window"]),
        "smoothing": _smoothing(values["smoothing"], rule, given, TRAIN_RULES),
    }


@command("train")
@signatures.groups(training=options.training, rule=options.rule)
def train_cmd(
    ctx: typer.Context,
    feats: Annotated[
        list[Path],
        typer.Argument(
            metavar="FEATS_JSON",
            help="A labelled feature store (legacy layout too); after it, kept clips (`predict --keep-events`) "
            "to learn from too.",
        ),
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="RUN_DIR", help="model.pt, config.json, ... go here.")
    ],
    representation: Annotated[
        str, typer.Option("--representation", "-r", metavar="NAME", help=_REPRESENTATION_HELP)
    ] = TrainConfig.model_fields["representation"].default,
    method: Annotated[str | None, typer.Option("--method", metavar="NAME", help=_METHOD_HELP)] = None,
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            metavar="N",
            help="Seed of the weights, shuffling and validation part.",
            rich_help_panel=options.MODEL,
        ),
    ] = TrainConfig.model_fields["seed"].default,
    val_split_by: Annotated[
        str | None,
        typer.Option(
            "--val-split-by",
            metavar="frame|video",
            help="Early-stopping part: random frames (default) or videos.",
            rich_help_panel=options.MODEL,
        ),
    ] = None,
    hard_negative_weight: Annotated[
        float | None,
        typer.Option(
            "--hard-negative-weight",
            metavar="W",
            help=f"Weight of a kept clip's frames labelled 0 (1 to {MAX_HARD_NEGATIVE_WEIGHT:g}; default "
            f"{HARD_NEGATIVE_WEIGHT:g}).",
            rich_help_panel=options.MODEL,
        ),
    ] = None,
    training: dict = None,
    rule: dict = None,
    frame_rate: options.FrameRate = DEFAULT_FRAME_RATE,
) -> None:
    """Train the handover classifier on a labelled feature store (and kept clips of its false starts).

    Writes RUN_DIR/model.pt, config.json, metrics.json (training and validation scores) and curves.png.
    """
    from handover_cli import api
    from handover_cli.learning.features import get_representation
    from handover_cli.learning.option_values import make_config

    name = get_representation(representation).name
    values = _training(training, rule, signatures.given_options(ctx))
    config = make_config(
        representation=name, method=method, seed=seed, val_split_by=val_split_by,
        hard_negative_weight=hard_negative_weight, **values,
    )  # fmt: skip
    api.train(feats, output, config, frame_rate=frame_rate, progress=progress())


retired("train-mlp", "it trained the default method, not an MLP: run `handover train --method mlp`")


def eval_protocol(
    splits: Annotated[
        str,
        typer.Option("--splits", metavar="N|loo", help="Number of splits (folds by video); loo: leave one video out."),
    ] = str(signatures.default_of(EvalOptions, "splits")),
    split_by: Annotated[
        str | None,
        typer.Option(
            "--split-by",
            metavar="frame|video|paper|both|stream",
            help="frame: random 80/20, balanced test set (default); video: whole videos held out; paper: the authors' "
            "split (each class of video 80/20); both: frame and video; stream: by video, then each fold's test "
            "videos spliced into streams and judged by onset delay and false starts, as predict decides.",
        ),
    ] = signatures.default_of(EvalOptions, "split_by"),
    representation: Annotated[
        list[str], typer.Option("--representation", "-r", metavar="NAME[,NAME]|all", help=_REPRESENTATION_HELP)
    ] = signatures.default_of(EvalOptions, "representation"),
    method: Annotated[
        list[str], typer.Option("--method", metavar="NAME[,NAME]|all", help=_METHOD_HELP)
    ] = signatures.default_of(EvalOptions, "method"),
    seed: Annotated[
        int,
        typer.Option("--seed", metavar="N", help="Seed of the splits and of every fit.", rich_help_panel=options.MODEL),
    ] = signatures.default_of(EvalConfig, "seed"),
    splits_file: Annotated[
        Path | None,
        typer.Option("--splits-file", metavar="SPLITS_JSON", help="Reuse the splits a previous eval saved."),
    ] = signatures.default_of(EvalOptions, "splits_file"),
    test_fraction: Annotated[
        float, typer.Option("--test-fraction", metavar="F", help="By frame: the test share.")
    ] = signatures.default_of(EvalOptions, "test_fraction"),
    jobs: Annotated[
        int,
        typer.Option(
            "--jobs",
            "-j",
            metavar="N",
            help="Fit the splits side by side in N processes (0: one per CPU); the numbers are the same for any N.",
        ),
    ] = signatures.default_of(EvalOptions, "jobs"),
    frame_rate: options.FrameRate = signatures.default_of(EvalOptions, "frame_rate"),
) -> None:
    """`EvalOptions`' settings but the preset (the training group's), each named and defaulted as its field; `seed`
    shows `EvalConfig`'s, the one used when not given."""


@command("eval", aliases=("evaluate",))
@signatures.groups(protocol=eval_protocol, training=options.training, rule=options.rule)
def eval_cmd(
    ctx: typer.Context,
    feats: Annotated[Path, typer.Argument(metavar="FEATS_JSON", help="A labelled feature store (legacy layout too).")],
    output: Annotated[
        Path, typer.Option("--output", "-o", metavar="RUN_DIR", help="splits.json, metrics.json, ... here.")
    ],
    protocol: dict = None,
    seeds: Annotated[
        str | None,
        typer.Option(
            "--seeds",
            metavar="A-B|A,B,...",
            help="By video or stream: run once per fold seed (RUN_DIR/seed-N/) and pool them in RUN_DIR/metrics.json, "
            "stream figures with intervals over recordings.",
            rich_help_panel=options.MODEL,
        ),
    ] = None,
    training: dict = None,
    rule: dict = None,
) -> None:
    """Evaluate representations and methods over repeated, saved train/test splits.

    Writes RUN_DIR/splits.json, metrics.json, roc.png and confusion.png (with --split-by both: one set in
    RUN_DIR/frame/ and one in RUN_DIR/video/) and prints mean ± std over the splits on stderr. Every result is
    scored twice: rule (a frame without a detected object counts as label 0, the paper's) and stored (the
    stored label, end to end).
    """
    from handover_cli import api
    from handover_cli.config import build

    given = signatures.given_options(ctx)
    overrides = _training(training, rule, given)
    # a seed not given is None: --seeds refuses only a given one
    chosen = {**protocol, "seed": protocol["seed"] if "seed" in given else None, "preset": overrides.pop("preset")}
    fits = build(TrainConfig, **{name: value for name, value in overrides.items() if value is not None})
    api.evaluate(feats, output, EvalOptions(**chosen), fits, seeds=seeds, progress=progress())


def predict_settings(
    model: Annotated[
        Path, typer.Option("--model", "-m", metavar="RUN_DIR", help="A run folder `handover train` wrote.")
    ] = ...,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            metavar="FILE",
            help="Write the JSON lines to FILE (atomically) instead of stdout.",
            rich_help_panel=options.OUTPUT,
        ),
    ] = None,
    annotate: Annotated[
        Path | None,
        typer.Option(
            "--annotate",
            metavar="DIR",
            help="Draw detections and decisions: DIR/<video>_<frame>.jpg or <video>.mp4.",
            rich_help_panel=options.OUTPUT,
        ),
    ] = None,
    events: Annotated[
        bool | None,
        typer.Option(
            "--events/--no-events",
            help="Onset event lines (default: for videos, and whenever --smoothing is set).",
            rich_help_panel=options.OUTPUT,
        ),
    ] = None,
    features: Annotated[
        bool,
        typer.Option(
            "--features/--no-features", help="Include each frame's feature values.", rich_help_panel=options.OUTPUT
        ),
    ] = signatures.default_of(PredictConfig, "features"),
    keep_events: Annotated[
        Path | None,
        typer.Option(
            "--keep-events",
            metavar="DIR",
            help="Around each handover_start, 3 s before to 2 s after, keep the frames, their detections and "
            "images as a store DIR/<video>_<frame>.json, to label (`handover label`) and train on.",
            rich_help_panel=options.OUTPUT,
        ),
    ] = None,
    smoothing: Annotated[
        str | None,
        typer.Option(
            "--smoothing",
            "--smooth",
            metavar="none|ema|hysteresis",
            help="Per-video decision rule (default: the model's).",
            rich_help_panel=options.DECISION,
        ),
    ] = None,
    object_classes: Annotated[
        list[str] | None,
        typer.Option(
            "--object-classes",
            "--object-class",
            metavar="NAME",
            help="Object class (repeatable; default: the model's, else apple).",
            rich_help_panel=options.PERCEPTION,
        ),
    ] = None,
    frame_rate: options.FrameRate = signatures.default_of(PredictConfig, "frame_rate"),
) -> None:
    """`PredictConfig`'s settings, each named as its field, with its defaults; `smoothing` the rule's name,
    `object_classes` perception's."""


def _predict_config(settings: dict, rule: dict, perception: dict, given: set[str]):
    """The `PredictConfig` predict's option groups give, its perception the options given only (None: none; the
    stage fills the rest from the model's training store and the profile, `session.extract_options`)."""
    from handover_cli.stages.extract import extract_config

    values = dict(settings)
    classes = values.pop("object_classes")
    smoothing = _smoothing(values.pop("smoothing"), rule, given, PREDICT_RULES)
    chosen = {**perception, "object_classes": classes}
    taken = {name: value for name, value in chosen.items() if name in given}
    extract = extract_config(**taken) if taken else None
    return PredictConfig(**values, smoothing=smoothing, extract=extract)


@command("predict")
@signatures.groups(settings=predict_settings, rule=options.rule, perception=options.perception, live=options.live)
def predict_cmd(
    ctx: typer.Context,
    inputs: Annotated[
        list[Path],
        typer.Argument(
            metavar="INPUT", help="Images, frames folders, videos or feature stores (feats.json, legacy too)."
        ),
    ] = None,
    settings: dict = None,
    rule: dict = None,
    perception: dict = None,
    live: dict = None,
) -> None:
    """Classify images, folders, videos or feature stores with a trained model; or a live camera or stream.

    One JSON line per frame on stdout (or -o FILE); onset events as lines with an "event" field.
    Images and videos go through the same perception modules and options as `handover extract`.
    Live (--camera/--source): the newest frame is processed, each line carries captured_at, decided_at and
    latency_s; Ctrl-C stops with a summary.
    """
    from handover_cli.stages.live.stops import sigterm_stops

    # A live run's SIGTERM handler comes before the imports, which take seconds: a stop meanwhile is held, and the
    # run ends with its summary as it starts.
    with sigterm_stops() if live["camera"] is not None or live["source"] is not None else contextlib.nullcontext():
        from handover_cli import api
        from handover_cli.config import LiveOptions, build
        from handover_cli.errors import InputError
        from handover_cli.stages.live.pipeline import check_live_options

        given = signatures.given_options(ctx)
        is_live = check_live_options(given)
        config = _predict_config(settings, rule, perception, given)
        if not is_live:
            api.predict(inputs or [], config, collect=False, progress=progress())
            return
        live_options = build(LiveOptions, **{name: live[name] for name in LiveOptions.model_fields})
        if inputs:
            raise InputError(f"{inputs[0]}: INPUT is not taken with --camera/--source; give one or the other")
        api.run_live(config, live_options, progress=progress())
