"""What the image baselines are and how they are set: the three methods (`e2e-alexnet`, `e2e-resnet50` on the
frames, `skeleton-resnet50` on the rendered skeleton) and their options (`config.ImageSettings`, in
`TrainConfig.extra`), checked on use and parsed from `--image-option NAME=VALUE` with one line naming the option
when a value is wrong. Importable without torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from pydantic import ValidationError

from handover_cli.config import ImageSettings, option_error
from handover_cli.errors import InputError
from handover_cli.schemas import TrainConfig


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
        problem = option_error(err)
        known = ", ".join(ImageSettings.model_fields)
        raise InputError(f"{method.name}: option {problem.line(repr(problem.field))} (options: {known})") from None


def image_extra(image_option: Sequence[str] = (), no_pretrained: bool = False) -> dict:
    """`--image-option NAME=VALUE`s and `--no-pretrained` (= `pretrained=false`) as a checked `TrainConfig.extra`."""
    return parse_image_options([*image_option, *(["pretrained=false"] if no_pretrained else [])])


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
        raise InputError(f"--image-option {option_error(err)}") from None
