"""The extraction options `predict` and live perceive a model's pixels with. Apart from `classify` because it needs
`perception.objects`, whose torchvision `eval`, which judges streams through a session, must not import."""

from __future__ import annotations

from handover_cli.config import ExtractConfig
from handover_cli.console import Reporter
from handover_cli.perception.objects import resolve_classes
from handover_cli.perception.profiles import recorded_setup
from handover_cli.session.classify import (
    PredictConfig,
    TrainedOn,
    check_object_classes,
    warn_other_profile,
    warn_other_setup,
)
from handover_cli.vocab import COCO_CATEGORIES


def perception_config(config: PredictConfig, trained: TrainedOn, reporter: Reporter) -> ExtractConfig:
    """The extraction options for pixels: the model's object classes (`trained.classes`) unless --object-classes
    was given; one warning line when `--profile` is not the one the model's training store was extracted with, and
    one per realtime setting (`--objects`, `--hands`) not the one it was trained with (`trained.setup`)."""
    extract = config.extract or ExtractConfig()
    if trained.classes and "object_classes" not in extract.model_fields_set:
        extract = extract.model_copy(update={"object_classes": list(trained.classes)})
    requested = resolve_classes(extract.object_classes, COCO_CATEGORIES)  # `any` -> the class names it stands for
    check_object_classes(requested, trained.classes, "--object-classes", reporter)
    warn_other_profile(extract.profile, trained.profile, None, reporter)
    warn_other_setup(recorded_setup(extract.profile, extract.model_dump()), trained.setup, None, reporter)
    return extract
