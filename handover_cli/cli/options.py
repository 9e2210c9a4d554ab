"""The option groups several commands take, each declared once as a signature fragment (a function whose parameters
are typer options in the `Annotated` style: flag, metavar, help, help panel, default; `signatures.groups` puts a
fragment's parameters into each command that takes it), and the help panels. A parameter is named as the config
field it sets, and its flag is that name (`object_classes` -> `--object-classes`), so an error about a field names
its flag; an older spelling stays as a second flag (`--object-class`). Defaults that a config model holds are read
from it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from handover_cli.cli.signatures import default_of, fit_help
from handover_cli.config import PAPER, PAPER_EPOCHS, PROFILE_NAMES, ExtractConfig, LiveOptions, SmoothingConfig
from handover_cli.config.perception import DETECTOR_MAX_SIZE, DETECTOR_MIN_SIZE
from handover_cli.devices import PRECISION_NAMES
from handover_cli.learning import choices

# The help panels of the commands with many options (`predict --help` reads in them); the rest stay in "Options".
PERCEPTION = "Perception"
VIDEO = "Video inputs"
MODEL = "Model"
DECISION = "Decision rule"
OUTPUT = "Output"
LIVE = "Live"
CLUSTER = "Shards and Ray"
BUDGET_HELP = "The fastest decision within N false alarms an hour on training streams; default: the event cost."
PROFILE_METAVAR = "|".join(PROFILE_NAMES)

# --- perception: `extract` and `predict` (ExtractConfig's fields and defaults) ------------------------------------


def perception(
    detector: Annotated[
        str,
        typer.Option("--detector", metavar="resnet50|mobilenet", help="Object detector.", rich_help_panel=PERCEPTION),
    ] = default_of(ExtractConfig, "detector"),
    objects: Annotated[
        str | None,
        typer.Option(
            "--objects",
            metavar="hand|resnet50|mobilenet|yolo11n",
            help="--profile realtime's objects: the hand proxy (default) or that detector.",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "objects"),
    hands: Annotated[
        bool,
        typer.Option(
            "--hands",
            help="--profile realtime: each hand's 21 landmarks too (MediaPipe Hands; 40-53 ms a frame more).",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "hands"),
    detector_weights: Annotated[
        Path | None,
        typer.Option(
            "--detector-weights",
            metavar="PATH",
            help="A fine-tuned detector checkpoint instead of COCO's.",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "detector_weights"),
    object_score: Annotated[
        float,
        typer.Option(
            "--object-score", metavar="S", help="Keep objects scoring at least S.", rich_help_panel=PERCEPTION
        ),
    ] = default_of(ExtractConfig, "object_score"),
    person_score: Annotated[
        float,
        typer.Option("--person-score", metavar="S", help="Keep people scoring at least S.", rich_help_panel=PERCEPTION),
    ] = default_of(ExtractConfig, "person_score"),
    face_prob: Annotated[
        float,
        typer.Option(
            "--face-prob", metavar="P", help="Keep faces with MTCNN probability >= P.", rich_help_panel=PERCEPTION
        ),
    ] = default_of(ExtractConfig, "face_prob"),
    headpose_weights: Annotated[
        Path | None,
        typer.Option(
            "--headpose-weights",
            metavar="PATH",
            help="Hopenet checkpoint (else $HANDOVER_HOPENET_WEIGHTS / cache).",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "headpose_weights"),
    device: Annotated[
        str,
        typer.Option(
            "--device",
            metavar="auto|cpu|cuda[:N]|mps",
            help="auto: cuda, then mps, then cpu.",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "device"),
    precision: Annotated[
        str,
        typer.Option(
            "--precision",
            metavar=PRECISION_NAMES,
            help="auto: fp16 on CUDA, bf16 on CPUs with native bf16, else fp32.",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "precision"),
    batch_size: Annotated[
        int, typer.Option("--batch-size", metavar="N", help="Frames per model call.", rich_help_panel=PERCEPTION)
    ] = default_of(ExtractConfig, "batch_size"),
    workers: Annotated[
        int,
        typer.Option(
            "--workers", metavar="N", help="Threads decoding frames ahead (0: inline).", rich_help_panel=PERCEPTION
        ),
    ] = default_of(ExtractConfig, "workers"),
    min_size: Annotated[
        int | None,
        typer.Option(
            "--min-size",
            metavar="PX",
            help=f"Detector input's shorter side ({DETECTOR_MIN_SIZE}).",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "min_size"),
    max_size: Annotated[
        int | None,
        typer.Option(
            "--max-size",
            metavar="PX",
            help=f"Detector input's longest side ({DETECTOR_MAX_SIZE}).",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "max_size"),
    every: Annotated[
        int, typer.Option("--every", metavar="N", help="Video inputs: keep frames 0, N, 2N, ...", rich_help_panel=VIDEO)
    ] = default_of(ExtractConfig, "every"),
    fps: Annotated[
        float | None,
        typer.Option("--fps", metavar="F", help="Video inputs: keep F frames per second.", rich_help_panel=VIDEO),
    ] = default_of(ExtractConfig, "fps"),
    start: Annotated[
        float | None,
        typer.Option("--start", metavar="S", help="Video inputs: skip frames before S s.", rich_help_panel=VIDEO),
    ] = default_of(ExtractConfig, "start"),
    end: Annotated[
        float | None,
        typer.Option("--end", metavar="S", help="Video inputs: stop before S seconds.", rich_help_panel=VIDEO),
    ] = default_of(ExtractConfig, "end"),
    profile: Annotated[
        str,
        typer.Option(
            "--profile",
            metavar=PROFILE_METAVAR,
            help="Perception models: the paper's, smaller, MediaPipe for live use, or YOLO (AGPL, optional); "
            "options given still win. predict: default the profile of the model's training store.",
            rich_help_panel=PERCEPTION,
        ),
    ] = default_of(ExtractConfig, "profile"),
) -> None:
    """The perception models and their settings, and which frames of a video they see."""


# --- training: `train` and `eval` (TrainConfig's fields; None: not given, the preset's or the field's default) ----


def training(
    preset: Annotated[
        str,
        typer.Option(
            "--preset",
            metavar="default|paper",
            help="MLP recipe; paper = the authors' (and --method mlp).",
            rich_help_panel=MODEL,
        ),
    ] = "default",
    hidden: Annotated[
        str | None,
        typer.Option(
            "--hidden",
            metavar="N,N,...",
            help=fit_help("MLP hidden sizes (default {}; paper {}-...).", "hidden", PAPER["hidden"][0]),
            rich_help_panel=MODEL,
        ),
    ] = None,
    lr: Annotated[
        float | None,
        typer.Option(
            "--lr",
            metavar="LR",
            help=fit_help("MLP Adam learning rate (default {}; paper {}).", "lr", PAPER["lr"]),
            rich_help_panel=MODEL,
        ),
    ] = None,
    epochs: Annotated[
        int | None,
        typer.Option(
            "--epochs",
            metavar="N",
            help=fit_help(
                "MLP epochs (default {}; paper {} relative, {} abs.).",
                "epochs",
                PAPER_EPOCHS["relative"],
                PAPER_EPOCHS["absolute"],
            ),
            rich_help_panel=MODEL,
        ),
    ] = None,
    batch_size: Annotated[
        int | None,
        typer.Option(
            "--batch-size",
            metavar="N",
            help=fit_help("MLP frames per step (default {}; paper {}).", "batch_size", PAPER["batch_size"]),
            rich_help_panel=MODEL,
        ),
    ] = None,
    weight_decay: Annotated[
        float | None,
        typer.Option(
            "--weight-decay",
            metavar="W",
            help=fit_help("MLP Adam weight decay (default {}).", "weight_decay"),
            rich_help_panel=MODEL,
        ),
    ] = None,
    patience: Annotated[
        int | None,
        typer.Option(
            "--patience",
            metavar="N",
            help=fit_help("MLP early-stopping patience (default {}: none).", "patience"),
            rich_help_panel=MODEL,
        ),
    ] = None,
    val_fraction: Annotated[
        float | None,
        typer.Option(
            "--val-fraction",
            metavar="F",
            help=fit_help("Training part held out for early stopping ({}).", "val_fraction"),
            rich_help_panel=MODEL,
        ),
    ] = None,
    no_object_rule: Annotated[
        bool | None,
        typer.Option(
            "--no-object-rule/--no-no-object-rule",
            help=fit_help("No detected object => not a handover (default: {}).", "no_object_rule"),
            rich_help_panel=MODEL,
        ),
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(
            "--device",
            metavar="auto|cpu|cuda[:N]|mps",
            help=fit_help("Where it trains (MLP: {}; image baselines: auto).", "device"),
            rich_help_panel=MODEL,
        ),
    ] = None,
    image_option: Annotated[
        list[str],
        typer.Option(
            "--image-option",
            metavar="NAME=VALUE",
            help="Image baselines' settings, repeatable (see the docs: Baselines).",
            rich_help_panel=MODEL,
        ),
    ] = (),
    no_pretrained: Annotated[
        bool,
        typer.Option(
            "--no-pretrained", help="Image baselines: from scratch, not ImageNet weights.", rich_help_panel=MODEL
        ),
    ] = False,
    context: Annotated[
        int | None,
        typer.Option(
            "--context",
            metavar="K",
            help="Add the mean and delta of each input over the K previous frames of its video.",
            rich_help_panel=MODEL,
        ),
    ] = None,
    without: Annotated[
        list[str],
        typer.Option(
            "--without",
            metavar="|".join(choices.MODULES),
            help="Leave out one module's feature columns (repeatable).",
            rich_help_panel=MODEL,
        ),
    ] = (),
    augment: Annotated[
        list[str],
        typer.Option(
            "--augment",
            metavar="|".join(choices.AUGMENTATIONS),
            help="Train on mirrored copies too (the other hand, the mirrored room).",
            rich_help_panel=MODEL,
        ),
    ] = (),
    window: Annotated[
        str | None,
        typer.Option(
            "--window",
            metavar="N|Ss|auto",
            help="Decide on the mean probability over a frame and the N - 1 before it in its video, or over the last "
            "S seconds (1.5s); auto: chosen with the decision rule on streams of training videos (default for hgb "
            "and logreg; 1, per frame, otherwise).",
            rich_help_panel=DECISION,
        ),
    ] = None,
    smoothing: Annotated[
        str | None,
        typer.Option(
            "--smoothing",
            "--smooth",
            metavar="auto|none|ema|hysteresis",
            help="The decision rule the model carries for predict and live; auto: chosen with the window (default "
            "for hgb and logreg; none, per frame, otherwise).",
            rich_help_panel=DECISION,
        ),
    ] = None,
    false_alarms_per_hour: Annotated[
        float | None,
        typer.Option("--false-alarms-per-hour", metavar="N", help=BUDGET_HELP, rich_help_panel=DECISION),
    ] = None,
) -> None:
    """The recipe of a fit and the decision its model carries."""


# --- the decision rule's shape: `predict` (replacing the model's), `train` and `eval` (the rule the model carries) -


def rule(
    ema_alpha: Annotated[
        float,
        typer.Option("--ema-alpha", metavar="A", help="ema: weight of the newest frame.", rich_help_panel=DECISION),
    ] = default_of(SmoothingConfig, "ema_alpha"),
    ema_tau: Annotated[
        float | None,
        typer.Option(
            "--ema-tau",
            metavar="S",
            help="ema: time constant in seconds instead (the same at any fps).",
            rich_help_panel=DECISION,
        ),
    ] = default_of(SmoothingConfig, "ema_tau"),
    on: Annotated[
        float,
        typer.Option("--on", metavar="P", help="hysteresis: turn on at probability >= P ...", rich_help_panel=DECISION),
    ] = default_of(SmoothingConfig, "on"),
    off: Annotated[
        float, typer.Option("--off", metavar="P", help="hysteresis: ... and off below P ...", rich_help_panel=DECISION)
    ] = default_of(SmoothingConfig, "off"),
    min_frames: Annotated[
        int,
        typer.Option(
            "--min-frames", metavar="N", help="hysteresis: ... for N frames in a row.", rich_help_panel=DECISION
        ),
    ] = default_of(SmoothingConfig, "min_frames"),
    min_duration: Annotated[
        float | None,
        typer.Option(
            "--min-duration",
            metavar="S",
            help="hysteresis: ... held for S seconds instead of N frames.",
            rich_help_panel=DECISION,
        ),
    ] = default_of(SmoothingConfig, "min_duration"),
) -> None:
    """The shape of an ema or hysteresis rule (SmoothingConfig's fields and defaults)."""


# --- live: `predict --camera/--source` (LiveOptions' fields and defaults, and the source) -------------------------


def live(
    camera: Annotated[
        int | None,
        typer.Option("--camera", metavar="N", help="Live: the local camera N (OpenCV).", rich_help_panel=LIVE),
    ] = default_of(LiveOptions, "camera"),
    source: Annotated[
        str | None,
        typer.Option(
            "--source",
            metavar="URL",
            help="Live: an RTSP/HTTP stream, or a video file (see --realtime).",
            rich_help_panel=LIVE,
        ),
    ] = default_of(LiveOptions, "source"),
    realtime: Annotated[
        bool,
        typer.Option("--realtime", help="Live: play a --source file at its own frame rate.", rich_help_panel=LIVE),
    ] = default_of(LiveOptions, "realtime"),
    max_latency: Annotated[
        float | None,
        typer.Option(
            "--max-latency",
            metavar="S",
            help="Live: skip a frame older than S seconds when its turn comes.",
            rich_help_panel=LIVE,
        ),
    ] = default_of(LiveOptions, "max_latency"),
    stall_timeout: Annotated[
        float,
        typer.Option(
            "--stall-timeout",
            metavar="S",
            help="Live: fail when no frame arrives for S seconds.",
            rich_help_panel=LIVE,
        ),
    ] = default_of(LiveOptions, "stall_timeout"),
    events_only: Annotated[
        bool,
        typer.Option("--events-only", help="Live: print only handover_start/_end lines.", rich_help_panel=LIVE),
    ] = default_of(LiveOptions, "events_only"),
    preview: Annotated[
        int | None,
        typer.Option(
            "--preview",
            metavar="PORT",
            help="Live: annotated frames as an MJPEG page on 127.0.0.1:PORT.",
            rich_help_panel=LIVE,
        ),
    ] = default_of(LiveOptions, "preview"),
) -> None:
    """A live source and how it is run."""


# --- single options several commands share ---------------------------------------------------------------------

FrameRate = Annotated[
    float,
    typer.Option(
        "--frame-rate",
        metavar="FPS",
        help="Frames without a time (the authors' legacy store, plain image folders): time = frame number / FPS.",
    ),
]
# `datasets list` and `datasets fetch`.
DatasetsRoot = Annotated[Path, typer.Option("--root", metavar="DIR", help="Datasets live in DIR/<name>/.")]
