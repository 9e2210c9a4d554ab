"""Option types that several commands share, in typer's `Annotated` style: each carries its flag, metavar and
help; the default stays in each command's signature, where a reader of the command sees it (a test checks that the
commands sharing an option agree on its default)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.devices import PRECISION_NAMES
from handover_cli.learning import catalog


def given_options(ctx: typer.Context) -> set[str]:
    """The parameters given on the command line (the others keep their defaults, or a profile's value)."""
    # typer vendors its own click: compare the source's name, not the enum
    return {name for name in ctx.params if getattr(ctx.get_parameter_source(name), "name", "DEFAULT") != "DEFAULT"}


# Perception: `extract` and `predict`; the config fields (ExtractConfig) whose flag is spelt otherwise.
PERCEPTION_FLAGS = {"object_classes": "--object-class"}
Detector = Annotated[str, typer.Option("--detector", metavar="resnet50|mobilenet", help="Object detector.")]
DetectorWeights = Annotated[
    Path | None,
    typer.Option("--detector-weights", metavar="PATH", help="A fine-tuned detector checkpoint instead of COCO's."),
]
ObjectScore = Annotated[float, typer.Option("--object-score", metavar="S", help="Keep objects scoring at least S.")]
PersonScore = Annotated[float, typer.Option("--person-score", metavar="S", help="Keep people scoring at least S.")]
FaceProb = Annotated[float, typer.Option("--face-prob", metavar="P", help="Keep faces with MTCNN probability >= P.")]
HeadposeWeights = Annotated[
    Path | None,
    typer.Option(
        "--headpose-weights", metavar="PATH", help="Hopenet checkpoint (else $HANDOVER_HOPENET_WEIGHTS / cache)."
    ),
]
PerceptionDevice = Annotated[
    str, typer.Option("--device", metavar="auto|cpu|cuda[:N]|mps", help="auto: cuda, then mps, then cpu.")
]
Precision = Annotated[
    str,
    typer.Option(
        "--precision", metavar=PRECISION_NAMES, help="auto: fp16 on CUDA, bf16 on CPUs with native bf16, else fp32."
    ),
]
FramesPerCall = Annotated[int, typer.Option("--batch-size", metavar="N", help="Frames per model call.")]
Workers = Annotated[int, typer.Option("--workers", metavar="N", help="Threads decoding frames ahead (0: inline).")]
MinSize = Annotated[int | None, typer.Option("--min-size", metavar="PX", help="Detector input's shorter side (800).")]
MaxSize = Annotated[int | None, typer.Option("--max-size", metavar="PX", help="Detector input's longest side (1333).")]
VideoEvery = Annotated[int, typer.Option("--every", metavar="N", help="Video inputs: keep frames 0, N, 2N, ...")]
VideoFps = Annotated[float | None, typer.Option("--fps", metavar="F", help="Video inputs: keep F frames per second.")]
VideoStart = Annotated[float | None, typer.Option("--start", metavar="S", help="Video inputs: skip frames before S s.")]
VideoEnd = Annotated[float | None, typer.Option("--end", metavar="S", help="Video inputs: stop before S seconds.")]
Profile = Annotated[
    str,
    typer.Option(
        "--profile",
        metavar="accurate|fast|realtime",
        help="Perception models: the paper's, smaller, or YOLO for live use (options given still win).",
    ),
]

# Training: `train` and `eval`; None means "the preset's value".
Preset = Annotated[
    str, typer.Option("--preset", metavar="default|paper", help="MLP recipe; paper = the authors' (and --method mlp).")
]
Hidden = Annotated[
    str | None, typer.Option("--hidden", metavar="N,N,...", help="MLP hidden sizes (default 256,128; paper 512-...).")
]
LearningRate = Annotated[
    float | None, typer.Option("--lr", metavar="LR", help="MLP Adam learning rate (default 2e-3; paper 1e-6).")
]
Epochs = Annotated[
    int | None, typer.Option("--epochs", metavar="N", help="MLP epochs (default 120; paper 500 relative, 100 abs.).")
]
MlpBatchSize = Annotated[
    int | None, typer.Option("--batch-size", metavar="N", help="MLP frames per step (default 128; paper 64).")
]
WeightDecay = Annotated[
    float | None, typer.Option("--weight-decay", metavar="W", help="MLP Adam weight decay (default 0).")
]
Patience = Annotated[
    int | None, typer.Option("--patience", metavar="N", help="MLP early-stopping patience (default 0: none).")
]
ValFraction = Annotated[
    float | None, typer.Option("--val-fraction", metavar="F", help="Training part held out for early stopping (0).")
]
Context = Annotated[
    int | None,
    typer.Option(
        "--context", metavar="K", help="Add the mean and delta of each input over the K previous frames of its video."
    ),
]
Window = Annotated[
    str | None,
    typer.Option(
        "--window",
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
        metavar="auto|none|ema|hysteresis",
        help="The decision rule the model carries for predict and live; auto: chosen with the window (default "
        "for hgb and logreg; none, per frame, otherwise).",
    ),
]
# The decision rule: `predict` (replacing the model's), `train` and `eval` (the rule the model carries).
EmaAlpha = Annotated[float, typer.Option("--ema-alpha", metavar="A", help="ema: weight of the newest frame.")]
EmaTau = Annotated[
    float | None,
    typer.Option("--ema-tau", metavar="S", help="ema: time constant in seconds instead (the same at any fps)."),
]
On = Annotated[float, typer.Option("--on", metavar="P", help="hysteresis: turn on at probability >= P ...")]
Off = Annotated[float, typer.Option("--off", metavar="P", help="hysteresis: ... and off below P ...")]
MinFrames = Annotated[int, typer.Option("--min-frames", metavar="N", help="hysteresis: ... for N frames in a row.")]
MinDuration = Annotated[
    float | None,
    typer.Option("--min-duration", metavar="S", help="hysteresis: ... held for S seconds instead of N frames."),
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
        "--without", metavar="|".join(catalog.MODULES), help="Leave out one module's feature columns (repeatable)."
    ),
]
Augment = Annotated[
    list[str],
    typer.Option(
        "--augment", metavar="mirror", help="Train on mirrored copies too (the other hand, the mirrored room)."
    ),
]
NoObjectRule = Annotated[
    bool | None,
    typer.Option("--no-object-rule/--no-no-object-rule", help="No detected object => not a handover (default: on)."),
]
TrainDevice = Annotated[
    str | None,
    typer.Option(
        "--device", metavar="auto|cpu|cuda[:N]|mps", help="Where it trains (MLP: cpu; image baselines: auto)."
    ),
]
ImageOption = Annotated[
    list[str],
    typer.Option(
        "--image-option", metavar="NAME=VALUE", help="Image baselines' settings, repeatable (see the docs: Baselines)."
    ),
]
NoPretrained = Annotated[
    bool, typer.Option("--no-pretrained", help="Image baselines: from scratch, not ImageNet weights.")
]

# `datasets list` and `datasets fetch`.
DatasetsRoot = Annotated[
    Path, typer.Option("--root", metavar="DIR", help="Datasets live in DIR/<name>/ (default: ./datasets).")
]
