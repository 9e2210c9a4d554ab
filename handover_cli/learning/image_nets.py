"""The image baselines' networks: an ImageNet backbone (AlexNet or ResNet-50, torchvision's architecture up to its
last layer) with a new one-logit head, the torchvision ImageNet weights loaded into the backbone from the hub cache
(never downloaded), and the ImageNet input normalisation.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchvision.models import alexnet, resnet50

from handover_cli.errors import InputError, MissingWeightsError, first_line
from handover_cli.perception import weights as weight_registry

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ImageClassifier(nn.Module):
    """backbone (image -> feature vector) + head (Linear -> one logit)."""

    def __init__(self, arch: str):
        super().__init__()
        if arch == "alexnet":
            net = alexnet(weights=None)
            self.backbone = nn.Sequential(net.features, net.avgpool, nn.Flatten(), *net.classifier[:-1])
            self.head = nn.Linear(net.classifier[-1].in_features, 1)
        elif arch == "resnet50":
            net = resnet50(weights=None)
            self.backbone = nn.Sequential(*list(net.children())[:-1], nn.Flatten())
            self.head = nn.Linear(net.fc.in_features, 1)
        else:
            raise ValueError(f"unknown architecture {arch!r}")
        self.arch = arch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x)).squeeze(-1)


def imagenet_weights_path(arch: str) -> Path:
    return weight_registry.SPECS[arch].path()


def load_imagenet_backbone(model: ImageClassifier, method_name: str) -> None:
    """The torchvision ImageNet weights from the hub cache into the backbone; never downloads."""
    weights = weight_registry.SPECS[model.arch].weights
    path = imagenet_weights_path(model.arch)
    if not path.is_file():
        raise MissingWeightsError(
            [
                f"{path.name} ({weights}, for {method_name}) is missing: copy it to {path}, "
                f"run `handover models fetch {model.arch}` on a machine with network, "
                "or train from scratch with --no-pretrained (extra pretrained=false)"
            ]
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for a damaged file
        raise InputError(f"{path}: cannot be read as {weights} ({type(err).__name__}); replace the file") from err
    # The torchvision state dict names the whole net; ours splits it into backbone and head (the head is new).
    reference = alexnet(weights=None) if model.arch == "alexnet" else resnet50(weights=None)
    try:
        reference.load_state_dict(state)
    except RuntimeError as err:
        raise InputError(f"{path}: not {weights} ({first_line(err)}); replace the file") from err
    if model.arch == "alexnet":
        source = nn.Sequential(reference.features, reference.avgpool, nn.Flatten(), *reference.classifier[:-1])
    else:
        source = nn.Sequential(*list(reference.children())[:-1], nn.Flatten())
    model.backbone.load_state_dict(source.state_dict())


def normalise(batch: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(IMAGENET_MEAN, device=batch.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=batch.device).view(1, 3, 1, 1)
    return (batch.float() / 255.0 - mean) / std
