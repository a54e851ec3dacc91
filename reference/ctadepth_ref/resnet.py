"""ResNet18 trunk in torchvision's layout (no torchvision dependency) and DRO's context nets."""
from __future__ import annotations

from typing import List

import torch
import torch.nn as nn
import torch.nn.functional as F


class BasicBlock(nn.Module):
    """torchvision BasicBlock: conv3x3(s)-BN-ReLU-conv3x3-BN + identity/downsample, ReLU."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=False)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride, 0, bias=False),
                nn.BatchNorm2d(planes),
            )
        else:
            self.downsample = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


def _make_layer(inplanes: int, planes: int, stride: int) -> nn.Sequential:
    return nn.Sequential(BasicBlock(inplanes, planes, stride), BasicBlock(planes, planes, 1))


class ResNetTrunk(nn.Module):
    """conv1 7x7/2 p3 (no bias), bn1, relu, maxpool 3/2 p1, layer1..layerN (2 BasicBlocks each).

    ``widths`` are the layer widths; conv1 outputs widths[0]. Layer 1 has stride 1, the others 2.
    """

    def __init__(self, in_channels: int, widths: List[int]):
        super().__init__()
        self.num_layers = len(widths)
        self.conv1 = nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(widths[0])
        self.relu = nn.ReLU(inplace=False)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes = widths[0]
        for i, w in enumerate(widths):
            setattr(self, f"layer{i + 1}", _make_layer(inplanes, w, 1 if i == 0 else 2))
            inplanes = w

    def forward_levels(self, x: torch.Tensor) -> List[torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        levels = []
        for i in range(self.num_layers):
            x = getattr(self, f"layer{i + 1}")(x)
            levels.append(x)
        return levels


class ContextNet(ResNetTrunk):
    """DRO ResNetEncoder(stride=8): conv1..layer3, x2 bilinear up of layer3 to layer2's size,
    upconv1 (3x3 + ReLU), cat[upconv1 out, layer2], upconv1_fusion (3x3 + ReLU), out_conv (3x3).
    Returns the raw out_conv output (hidden_dim + context_dim channels) at 1/8."""

    def __init__(self, in_channels: int, widths: List[int], up_dim: int, out_dim: int):
        assert len(widths) == 3
        super().__init__(in_channels, widths)
        self.upconv1 = nn.Sequential(nn.Conv2d(widths[2], up_dim, 3, 1, 1), nn.ReLU(inplace=False))
        self.upconv1_fusion = nn.Sequential(nn.Conv2d(up_dim + widths[1], up_dim, 3, 1, 1),
                                            nn.ReLU(inplace=False))
        self.out_conv = nn.Conv2d(up_dim, out_dim, 3, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, x2, x3 = self.forward_levels(x)
        up = F.interpolate(x3, size=x2.shape[-2:], mode="bilinear", align_corners=False)
        y = self.upconv1(up)
        y = self.upconv1_fusion(torch.cat([y, x2], dim=1))
        return self.out_conv(y)
