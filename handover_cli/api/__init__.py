"""The Python API: one function per command, for notebooks and scripts (`from handover_cli import api`); the
command line parses its options into the same config models and calls these functions.

Each function takes the command's inputs and outputs as arguments and its settings as the config model the
command builds (`ExtractConfig`, `LabelOptions`, `TrainConfig`, `EvalOptions`, `PredictConfig`, `LiveOptions`,
`FinetuneConfig`, each importable from here), so a field left out has the command's default; it returns the
artifact's model. Every argument is checked, strictly, against its annotation (`checks.py`): "2" is no number, a
dict no config. `progress=False` silences the progress bars and notices the command prints on stderr. Errors are
the command's one-line `HandoverError`s (`ConfigError` naming the setting). `steps.py` holds the pipeline's
commands (slice to predict and live), `tools.py` those around it (render-skeleton, finetune-detector, models,
datasets).

    store = api.read_store("feats.json")
    metrics = api.train("feats.json", "runs/mine", api.TrainConfig(method="hgb"))
    rule = api.SmoothingConfig(method="hysteresis")
    lines = api.predict(["clip.mp4"], api.PredictConfig(model="runs/mine", smoothing=rule))
    for line in api.live(api.PredictConfig(model="runs/mine"), api.LiveOptions(camera=0)): ...
"""

from handover_cli.api.steps import (
    evaluate,
    extract,
    label,
    live,
    merge,
    predict,
    read_store,
    resolved,
    run_live,
    slice_videos,
    train,
)
from handover_cli.api.tools import (
    datasets_fetch,
    datasets_list,
    finetune_detector,
    models_fetch,
    models_list,
    render_skeleton,
)
from handover_cli.config import (
    EvalOptions,
    ExtractConfig,
    FinetuneConfig,
    LabelOptions,
    LiveOptions,
    PredictConfig,
    SmoothingConfig,
    TrainConfig,
)

__all__ = [
    "EvalOptions",
    "ExtractConfig",
    "FinetuneConfig",
    "LabelOptions",
    "LiveOptions",
    "PredictConfig",
    "SmoothingConfig",
    "TrainConfig",
    "datasets_fetch",
    "datasets_list",
    "evaluate",
    "extract",
    "finetune_detector",
    "label",
    "live",
    "merge",
    "models_fetch",
    "models_list",
    "predict",
    "read_store",
    "resolved",
    "render_skeleton",
    "run_live",
    "slice_videos",
    "train",
]
