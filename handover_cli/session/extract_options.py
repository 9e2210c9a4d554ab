"""The extraction options `predict` and live perceive a model's pixels with. Apart from `classify` because it needs
`perception.objects`, whose torchvision `eval`, which judges streams through a session, must not import."""

from __future__ import annotations

from handover_cli.config import ExtractConfig
from handover_cli.console import Reporter
from handover_cli.perception.objects import resolve_classes
from handover_cli.perception.profiles import recorded_setup
from handover_cli.perception.run_settings import profile_config
from handover_cli.session.classify import (
    PredictConfig,
    TrainedOn,
    check_object_classes,
    warn_other_profile,
    warn_other_setup,
)
from handover_cli.vocab import COCO_CATEGORIES


def perception_config(config: PredictConfig, trained: TrainedOn) -> ExtractConfig:
    """The extraction options for pixels, resolved once the model is known: the options given, then what the
    model's training store was extracted with for those not given (its object classes, its profile, and with that
    profile realtime's `--objects` and `--hands`: `trained.setup`), then the profile's values for the rest."""
    extract = config.extract or ExtractConfig()
    given = extract.model_fields_set
    values = extract.model_dump(include=given)
    if trained.classes and "object_classes" not in given:
        values["object_classes"] = list(trained.classes)
    if trained.profile is not None and "profile" not in given:
        values["profile"] = trained.profile
    if values.get("profile", extract.profile) == trained.profile:
        values.update({name: value for name, value in trained.setup.items() if name not in given})
    return profile_config(values, set(values))


def warn_perception(extract: ExtractConfig, trained: TrainedOn, reporter: Reporter) -> None:
    """One warning line where the pixels are perceived otherwise than the model's training store was: other object
    classes (`--object-classes`), another `--profile`, another realtime setting (`--objects`, `--hands`)."""
    requested = resolve_classes(extract.object_classes, COCO_CATEGORIES)  # `any` -> the class names it stands for
    check_object_classes(requested, trained.classes, "--object-classes", reporter)
    warn_other_profile(extract.profile, trained.profile, None, reporter)
    warn_other_setup(recorded_setup(extract.profile, extract.model_dump()), trained.setup, None, reporter)
