"""The Python API: one function per command, for notebooks and scripts (`from handover_cli import api`).

Each function takes the command's inputs and outputs as arguments and its settings as keyword arguments named as
the command's options are (`--object-score` -> `object_score`), validated by the config model the command builds
(`ExtractConfig`, `LabelOptions`, `TrainConfig`, `SmoothingConfig`, `LiveOptions`, `FinetuneConfig`), so a setting
left out has the command's default; then it calls the stage function the command calls and returns the artifact's
model. Every argument is first checked, strictly, against the type declared where it goes (the functions'
signatures, the config models, the stage functions; `checks.py`): "2" is no number, 2.0 no whole number, "no" no
bool. `progress=False` silences the progress bars and notices the command prints on stderr. Errors are the
command's one-line `HandoverError`s (`ConfigError` naming the setting). `steps.py` holds the pipeline's commands
(slice to predict and live), `tools.py` those around it (render-skeleton, finetune-detector, models, datasets).

    store = api.read_store("feats.json")
    metrics = api.train("feats.json", "runs/mine", method="hgb")
    lines = api.predict(["clip.mp4"], "runs/mine", smoothing={"method": "hysteresis"})
    for line in api.live("runs/mine", camera=0): ...
"""

from handover_cli.api.steps import (
    IMAGE,
    PREDICT_FIELDS,
    RULE,
    evaluate,
    extract,
    label,
    live,
    merge,
    predict,
    read_store,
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

__all__ = [
    "IMAGE",
    "PREDICT_FIELDS",
    "RULE",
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
    "render_skeleton",
    "slice_videos",
    "train",
]
