"""Every setting a command takes, as a pydantic model whose `Field` constraints are the checks, and the one place
that turns a validation error into words.

A config error carries the field, the value and the problem (`errors.ConfigError`); its own line names the field,
and the command line's error guard (`cli.main`) names the flag instead: `batch_size` -> `--batch-size`, unless the
command registers another flag for the field. The defaults here are the command line's: `TrainConfig()` is what
`handover train FEATS` fits and `ExtractConfig()` what `handover extract` runs, and the CLI's option groups read
theirs from these models. Importable without torch, so `--help` stays fast.

One module per concern, each name importable from here: `strict` (the base model, the bounds several configs share,
the error translation), `decision` (a model's window and rule), `training` (train and eval) and `perception`
(extract, live, finetune-detector).
"""

from handover_cli.config.decision import (
    MAX_SPAN_S,
    MAX_WINDOW,
    MIN_SPAN_S,
    REPLACED_BY,
    RULE_OF,
    SECONDS,
    SmoothingConfig,
    UnshapedRule,
    check_window,
    decision_rule,
    ignored_options,
    window_seconds,
)
from handover_cli.config.perception import (
    MAX_DETECTOR_SIDE,
    MAX_ITERATIONS,
    MAX_STALL_S,
    MIN_DETECTOR_SIDE,
    ExtractConfig,
    FinetuneConfig,
    LiveOptions,
)
from handover_cli.config.strict import (
    MAX_FRAME_RATE,
    MAX_SEED,
    MAX_TIME_S,
    MIN_FRAME_RATE,
    Strict,
    ascii_digits,
    build,
    option_error,
)
from handover_cli.config.training import (
    BEFORE_DECISIONS,
    CHOOSING_METHODS,
    HARD_NEGATIVE_WEIGHT,
    MAX_BATCH,
    MAX_EPOCHS,
    MAX_FALSE_ALARMS_PER_HOUR,
    MAX_HARD_NEGATIVE_WEIGHT,
    MAX_WEIGHT_DECAY,
    MAX_WIDTH,
    PAPER,
    PAPER_EPOCHS,
    PRESETS,
    EvalConfig,
    ImageSettings,
    TrainConfig,
    decision_defaults,
    default_method,
    preset_values,
    stored_train,
    train_defaults,
)

__all__ = [
    "BEFORE_DECISIONS",
    "CHOOSING_METHODS",
    "EvalConfig",
    "ExtractConfig",
    "FinetuneConfig",
    "HARD_NEGATIVE_WEIGHT",
    "ImageSettings",
    "LiveOptions",
    "MAX_BATCH",
    "MAX_DETECTOR_SIDE",
    "MAX_EPOCHS",
    "MAX_FALSE_ALARMS_PER_HOUR",
    "MAX_FRAME_RATE",
    "MAX_HARD_NEGATIVE_WEIGHT",
    "MAX_ITERATIONS",
    "MAX_SEED",
    "MAX_SPAN_S",
    "MAX_STALL_S",
    "MAX_TIME_S",
    "MAX_WEIGHT_DECAY",
    "MAX_WIDTH",
    "MAX_WINDOW",
    "MIN_DETECTOR_SIDE",
    "MIN_FRAME_RATE",
    "MIN_SPAN_S",
    "PAPER",
    "PAPER_EPOCHS",
    "PRESETS",
    "REPLACED_BY",
    "RULE_OF",
    "SECONDS",
    "SmoothingConfig",
    "Strict",
    "TrainConfig",
    "UnshapedRule",
    "ascii_digits",
    "build",
    "check_window",
    "decision_defaults",
    "decision_rule",
    "default_method",
    "ignored_options",
    "option_error",
    "preset_values",
    "stored_train",
    "train_defaults",
    "window_seconds",
]
