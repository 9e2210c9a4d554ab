"""The names `train` and `eval` accept, with one line each, importable without numpy or torch so that the
command line's help can list them. The registries (`features.REPRESENTATIONS`, `methods.METHODS`) are checked
against these names by the tests; the modules `--without` and the augmentations `--augment` take are read from
`TrainConfig`'s types."""

from __future__ import annotations

from typing import get_args

from handover_cli.config import TrainConfig

REPRESENTATIONS = {
    "geometry": "ours (default): every distance between the upper-body keypoints and the object, in shoulder widths",
    "invariant": "lengths in shoulder widths, positions relative to the body, holding/other arm (the earlier default)",
    "relative": "the paper's 26: object present, keypoints minus the object centre, head angles",
    "absolute": "the paper's 29: object centre and size, keypoints in pixels, head angles",
    "relative-kwan2020": "the authors' code: keypoints minus the box's top-left corner",
    "absolute-kwan2020": "the authors' code: box as x1 y1 x2 y2",
    "normalised": "scale-free, but left and right as filmed (the earlier default)",
}
# What a representation takes after a `+` (`-r relative+reach`, `-r geometry+reach+hands`): columns from the
# fields only --profile realtime stores hold (learning/extra_features.py).
EXTRAS = {
    "reach": "how far each wrist is in front of its shoulder, in metres and in arm lengths (world_keypoints)",
    "hands": "how open each hand is (extract --hands) and how far BlazePose's hand points spread (hand_points)",
}
METHODS = {
    "hgb": "histogram gradient boosting, scikit-learn (default)",
    "mlp": "the paper's classifier, a multi-layer perceptron (torch); --preset paper is the authors' recipe",
    "logreg": "logistic regression on standardised inputs, scikit-learn",
    "e2e-alexnet": "image baseline: AlexNet on the frames (torchvision)",
    "e2e-resnet50": "image baseline: ResNet-50 on the frames (torchvision)",
    "skeleton-resnet50": "image baseline: ResNet-50 on rendered skeleton images",
}


def _literals(field: str) -> tuple[str, ...]:
    """The values a `TrainConfig` list field takes, as its `Literal` item type spells them (written once, there)."""
    (item,) = get_args(TrainConfig.model_fields[field].annotation)
    return get_args(item)


MODULES = _literals("without")
AUGMENTATIONS = _literals("augment")


def listing(names: dict[str, str]) -> str:
    return ", ".join(names)
