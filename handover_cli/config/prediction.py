"""`handover predict`'s settings besides its inputs (`PredictConfig`), with the other configs, so the command line
reads its defaults without loading the session (numpy, the models)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from handover_cli.config.decision import SmoothingConfig
from handover_cli.config.perception import ExtractConfig
from handover_cli.config.strict import DEFAULT_FRAME_RATE, paths_as_given


@dataclass(frozen=True)
class PredictConfig:
    """Everything `predict` needs besides its inputs. `smoothing` replaces the model's decision rule (None: the
    model's, per frame for a model without one); its threshold is replaced by the model's. `events=None` means: on
    for video inputs and whenever smoothing is given. Frames without a time get frame / `frame_rate`. `model` None: a
    model fitted in this process (eval's folds), with no run folder to read its object classes and profile from.
    `keep_events`: the folder each handover_start's clip is kept in (`keep_events.EventKeeper`)."""

    model: Path | None
    output: Path | None = None
    annotate: Path | None = None
    smoothing: SmoothingConfig | None = None
    events: bool | None = None
    features: bool = True
    extract: ExtractConfig | None = None
    frame_rate: float = DEFAULT_FRAME_RATE
    keep_events: Path | None = None

    def __post_init__(self) -> None:
        paths_as_given(self, "model", "output", "annotate", "keep_events")
