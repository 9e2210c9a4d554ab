"""What the image baselines are and how they are set: the three methods (`e2e-alexnet`, `e2e-resnet50` on the
frames, `skeleton-resnet50` on the rendered skeleton) and `ImageSettings`, their options in `TrainConfig.extra`,
checked on use and parsed from `--image-option NAME=VALUE` with one line naming the option when a value is wrong.
Importable without torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from pydantic import Field, ValidationError

from handover_cli.errors import InputError
from handover_cli.schemas import Strict, TrainConfig


class ImageSettings(Strict):
    """`TrainConfig.extra` of an image method."""

    resolution: int = Field(default=128, ge=64, description="input side in pixels (AlexNet needs at least 64)")
    epochs: int = Field(default=10, ge=1)
    batch_size: int = Field(default=16, ge=2)
    lr: float | None = Field(default=None, gt=0, description="Adam; None: 1e-4 end to end, 1e-3 head only")
    pretrained: bool = Field(default=True, description="ImageNet weights from the hub cache; False: from scratch")
    freeze_backbone: bool = Field(default=False, description="train the last layer only, on cached features")
    augment: bool = Field(default=True, description="random resized crop (+ flip on frames) while training")
    source_size: list[int] | None = Field(
        default=None, min_length=2, max_length=2, description="[W, H] of the frames, for legacy skeleton records"
    )

    @property
    def learning_rate(self) -> float:
        if self.lr is not None:
            return self.lr
        return 1e-3 if self.freeze_backbone else 1e-4


@dataclass(frozen=True)
class ImageMethod:
    name: str
    arch: Literal["alexnet", "resnet50"]
    source: Literal["frame", "skeleton"]

    @property
    def flips(self) -> bool:
        # A mirrored handover is still a handover (either hand may offer), so flipping frames keeps the label. A
        # flipped skeleton image would put the left-limb colour on the wrong side: no rendering ever looks like
        # that, so skeleton images are never flipped.
        return self.source == "frame"


SPECS = {
    method.name: method
    for method in (
        ImageMethod("e2e-alexnet", "alexnet", "frame"),
        ImageMethod("e2e-resnet50", "resnet50", "frame"),
        ImageMethod("skeleton-resnet50", "resnet50", "skeleton"),
    )
}


def settings_of(method: ImageMethod, config: TrainConfig) -> ImageSettings:
    try:
        return ImageSettings.model_validate(config.extra)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "extra"
        known = ", ".join(ImageSettings.model_fields)
        raise InputError(f"{method.name}: option {where!r}: {first['msg']} (options: {known})") from None


def parse_image_options(pairs: Sequence[str]) -> dict:
    """`["resolution=96", "pretrained=false", "source_size=640,480"]` -> a checked `TrainConfig.extra` dict."""
    extra: dict = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in ImageSettings.model_fields:
            known = ", ".join(ImageSettings.model_fields)
            raise InputError(f"--image-option {pair!r}: expected NAME=VALUE with NAME one of {known}")
        extra[name] = value.split(",") if name == "source_size" else (None if value.lower() == "none" else value)
    try:
        return ImageSettings.model_validate(extra).model_dump(include=set(extra))
    except ValidationError as err:
        first = err.errors()[0]
        raise InputError(f"--image-option {first['loc'][0]}: {first['msg']}") from None
