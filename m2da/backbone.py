"""ResNet encoders (torchvision): stage-4 features, then a 1x1 projection to d channels."""

from __future__ import annotations

import torch
from torch import nn
from torchvision import models

from .weights import load_matching, read_state_dict


class ResNetEncoder(nn.Module):
    """forward(x) -> (B, d, H/32, W/32); x: (B, in_channels, H, W).

    `weights` is an optional local torchvision state-dict file for the ResNet trunk.
    """

    def __init__(self, arch: str, in_channels: int, d_model: int, weights: str | None = None):
        super().__init__()
        net = getattr(models, arch)(weights=None)
        if weights:
            load_matching(net, read_state_dict(weights), weights)
        if in_channels != 3:
            conv = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
            conv.weight.data.copy_(net.conv1.weight.data.mean(1, keepdim=True).expand_as(conv.weight) * 3
                                   / in_channels)
            net.conv1 = conv
        self.trunk = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool,
                                   net.layer1, net.layer2, net.layer3, net.layer4)
        self.project = nn.Conv2d(net.fc.in_features, d_model, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(self.trunk(x))
