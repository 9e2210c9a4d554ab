"""Option types that several commands share, in typer's `Annotated` style: each carries its flag, metavar and
help; the default stays in each command's signature, where a reader of the command sees it (a test checks that the
commands sharing an option agree on its default)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.devices import PRECISION_NAMES
from handover_cli.learning import catalog

# The help panels of the commands with many options (`predict --help` reads in them); the rest stay in "Options".
PERCEPTION = "Perception"
VIDEO = "Video inputs"
MODEL = "Model"
DECISION = "Decision rule"
OUTPUT = "Output"
LIVE = "Live"
CLUSTER = "Shards and Ray"


def given_options(ctx: typer.Context) -> set[str]:
    """The parameters given on the command line (the others keep their defaults, or a profile's value)."""
    # typer vendors its own click: compare the source's name, not the enum
    return {name for name in ctx.params if getattr(ctx.get_parameter_source(name), "name", "DEFAULT") != "DEFAULT"}


# Perception: `extract` and `predict`; the config fields (ExtractConfig) whose flag is spelt otherwise.
PERCEPTION_FLAGS = {"object_classes": "--object-class"}
Detector = Annotated[
    str, typer.Option("--detector", rich_help_panel=PERCEPTION, metavar="resnet50|mobilenet", help="Object detector.")
]
DetectorWeights = Annotated[
    Path | None,
    typer.Option(
        "--detector-weights",
        rich_help_panel=PERCEPTION,
        metavar="PATH",
        help="A fine-tuned detector checkpoint instead of COCO's.",
    ),
]
ObjectScore = Annotated[
    float,
    typer.Option("--object-score", rich_help_panel=PERCEPTION, metavar="S", help="Keep objects scoring at least S."),
]
PersonScore = Annotated[
    float,
    typer.Option("--person-score", rich_help_panel=PERCEPTION, metavar="S", help="Keep people scoring at least S."),
]
FaceProb = Annotated[
    float,
    typer.Option(
        "--face-prob", rich_help_panel=PERCEPTION, metavar="P", help="Keep faces with MTCNN probability >= P."
    ),
]
HeadposeWeights = Annotated[
    Path | None,
    typer.Option(
        "--headpose-weights",
        rich_help_panel=PERCEPTION,
        metavar="PATH",
        help="Hopenet checkpoint (else $HANDOVER_HOPENET_WEIGHTS / cache).",
    ),
]
PerceptionDevice = Annotated[
    str,
    typer.Option(
        "--device", rich_help_panel=PERCEPTION, metavar="auto|cpu|cuda[:N]|mps", help="auto: cuda, then mps, then cpu."
    ),
]
Precision = Annotated[
    str,
    typer.Option(
        "--precision",
        rich_help_panel=PERCEPTION,
        metavar=PRECISION_NAMES,
        help="auto: fp16 on CUDA, bf16 on CPUs with native bf16, else fp32.",
    ),
]
FramesPerCall = Annotated[
    int, typer.Option("--batch-size", rich_help_panel=PERCEPTION, metavar="N", help="Frames per model call.")
]
Workers = Annotated[
    int,
    typer.Option(
        "--workers", rich_help_panel=PERCEPTION, metavar="N", help="Threads decoding frames ahead (0: inline)."
    ),
]
MinSize = Annotated[
    int | None,
    typer.Option("--min-size", rich_help_panel=PERCEPTION, metavar="PX", help="Detector input's shorter side (800)."),
]
MaxSize = Annotated[
    int | None,
    typer.Option("--max-size", rich_help_panel=PERCEPTION, metavar="PX", help="Detector input's longest side (1333)."),
]
VideoEvery = Annotated[
    int, typer.Option("--every", rich_help_panel=VIDEO, metavar="N", help="Video inputs: keep frames 0, N, 2N, ...")
]
VideoFps = Annotated[
    float | None,
    typer.Option("--fps", rich_help_panel=VIDEO, metavar="F", help="Video inputs: keep F frames per second."),
]
VideoStart = Annotated[
    float | None,
    typer.Option("--start", rich_help_panel=VIDEO, metavar="S", help="Video inputs: skip frames before S s."),
]
VideoEnd = Annotated[
    float | None, typer.Option("--end", rich_help_panel=VIDEO, metavar="S", help="Video inputs: stop before S seconds.")
]
Profile = Annotated[
    str,
    typer.Option(
        "--profile",
        rich_help_panel=PERCEPTION,
        metavar="accurate|fast|realtime",
        help="Perception models: the paper's, smaller, or YOLO for live use (options given still win).",
    ),
]

# Training: `train` and `eval`; None means "the preset's value".
Preset = Annotated[
    str,
    typer.Option(
        "--preset",
        rich_help_panel=MODEL,
        metavar="default|paper",
        help="MLP recipe; paper = the authors' (and --method mlp).",
    ),
]
Hidden = Annotated[
    str | None,
    typer.Option(
        "--hidden", rich_help_panel=MODEL, metavar="N,N,...", help="MLP hidden sizes (default 256,128; paper 512-...)."
    ),
]
LearningRate = Annotated[
    float | None,
    typer.Option(
        "--lr", rich_help_panel=MODEL, metavar="LR", help="MLP Adam learning rate (default 2e-3; paper 1e-6)."
    ),
]
Epochs = Annotated[
    int | None,
    typer.Option(
        "--epochs", rich_help_panel=MODEL, metavar="N", help="MLP epochs (default 120; paper 500 relative, 100 abs.)."
    ),
]
MlpBatchSize = Annotated[
    int | None,
    typer.Option(
        "--batch-size", rich_help_panel=MODEL, metavar="N", help="MLP frames per step (default 128; paper 64)."
    ),
]
WeightDecay = Annotated[
    float | None,
    typer.Option("--weight-decay", rich_help_panel=MODEL, metavar="W", help="MLP Adam weight decay (default 0)."),
]
Patience = Annotated[
    int | None,
    typer.Option(
        "--patience", rich_help_panel=MODEL, metavar="N", help="MLP early-stopping patience (default 0: none)."
    ),
]
ValFraction = Annotated[
    float | None,
    typer.Option(
        "--val-fraction", rich_help_panel=MODEL, metavar="F", help="Training part held out for early stopping (0)."
    ),
]
Context = Annotated[
    int | None,
    typer.Option(
        "--context",
        rich_help_panel=MODEL,
        metavar="K",
        help="Add the mean and delta of each input over the K previous frames of its video.",
    ),
]
Window = Annotated[
    str | None,
    typer.Option(
        "--window",
        rich_help_panel=DECISION,
        metavar="N|Ss|auto",
        help="Decide on the mean probability over a frame and the N - 1 before it in its video, or over the last S "
        "seconds (1.5s); auto: chosen with the decision rule on streams of training videos (default for hgb and "
        "logreg; 1, per frame, otherwise).",
    ),
]
TrainSmooth = Annotated[
    str | None,
    typer.Option(
        "--smooth",
        rich_help_panel=DECISION,
        metavar="auto|none|ema|hysteresis",
        help="The decision rule the model carries for predict and live; auto: chosen with the window (default "
        "for hgb and logreg; none, per frame, otherwise).",
    ),
]
# The decision rule: `predict` (replacing the model's), `train` and `eval` (the rule the model carries).
EmaAlpha = Annotated[
    float, typer.Option("--ema-alpha", rich_help_panel=DECISION, metavar="A", help="ema: weight of the newest frame.")
]
EmaTau = Annotated[
    float | None,
    typer.Option(
        "--ema-tau",
        rich_help_panel=DECISION,
        metavar="S",
        help="ema: time constant in seconds instead (the same at any fps).",
    ),
]
On = Annotated[
    float,
    typer.Option("--on", rich_help_panel=DECISION, metavar="P", help="hysteresis: turn on at probability >= P ..."),
]
Off = Annotated[
    float, typer.Option("--off", rich_help_panel=DECISION, metavar="P", help="hysteresis: ... and off below P ...")
]
MinFrames = Annotated[
    int,
    typer.Option("--min-frames", rich_help_panel=DECISION, metavar="N", help="hysteresis: ... for N frames in a row."),
]
MinDuration = Annotated[
    float | None,
    typer.Option(
        "--min-duration",
        rich_help_panel=DECISION,
        metavar="S",
        help="hysteresis: ... held for S seconds instead of N frames.",
    ),
]
FrameRate = Annotated[
    float,
    typer.Option(
        "--frame-rate",
        metavar="FPS",
        help="Frames without a time (the authors' legacy store, plain image folders): time = frame number / FPS.",
    ),
]
Without = Annotated[
    list[str],
    typer.Option(
        "--without",
        rich_help_panel=MODEL,
        metavar="|".join(catalog.MODULES),
        help="Leave out one module's feature columns (repeatable).",
    ),
]
Augment = Annotated[
    list[str],
    typer.Option(
        "--augment",
        rich_help_panel=MODEL,
        metavar="mirror",
        help="Train on mirrored copies too (the other hand, the mirrored room).",
    ),
]
NoObjectRule = Annotated[
    bool | None,
    typer.Option(
        "--no-object-rule/--no-no-object-rule",
        rich_help_panel=MODEL,
        help="No detected object => not a handover (default: on).",
    ),
]
TrainDevice = Annotated[
    str | None,
    typer.Option(
        "--device",
        rich_help_panel=MODEL,
        metavar="auto|cpu|cuda[:N]|mps",
        help="Where it trains (MLP: cpu; image baselines: auto).",
    ),
]
ImageOption = Annotated[
    list[str],
    typer.Option(
        "--image-option",
        rich_help_panel=MODEL,
        metavar="NAME=VALUE",
        help="Image baselines' settings, repeatable (see the docs: Baselines).",
    ),
]
NoPretrained = Annotated[
    bool,
    typer.Option("--no-pretrained", rich_help_panel=MODEL, help="Image baselines: from scratch, not ImageNet weights."),
]

# `datasets list` and `datasets fetch`.
DatasetsRoot = Annotated[
    Path, typer.Option("--root", metavar="DIR", help="Datasets live in DIR/<name>/ (default: ./datasets).")
]
