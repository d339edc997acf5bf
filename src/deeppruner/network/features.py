"""Feature extraction (paper section 3.1): a residual CNN with spatial pyramid pooling.

The same weights embed the left and the right image.  Best builds its cost volume at 1/4
resolution and refines at 1/2; Fast builds it at 1/8 and refines at 1/4 and then 1/2.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import DeepPrunerConfig
from .layers import conv_bn


class ResidualBlock(nn.Module):
    """Two 3x3 conv-bn layers with an identity (or 1x1 projected) shortcut, no final ReLU."""

    def __init__(self, in_planes: int, planes: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = conv_bn(in_planes, planes, 3, stride=stride, dilation=dilation, act="relu")
        self.conv2 = conv_bn(planes, planes, 3, dilation=dilation, act=None)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_planes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(in_planes, planes, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Residual update of ``x``."""
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.conv2(self.conv1(x)) + shortcut


def _stage(in_planes: int, planes: int, blocks: int, stride: int, dilation: int = 1) -> nn.Sequential:
    layers = [ResidualBlock(in_planes, planes, stride, dilation)]
    layers += [ResidualBlock(planes, planes, 1, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class FeatureExtractor(nn.Module):
    """SPP feature network.

    ``forward`` returns a tuple: the 32-channel matching features at the cost-volume level
    (1/4 for Best, 1/8 for Fast), then the left-image guidance features of each refinement
    stage, coarse first (Best: 1/2 with 32 channels; Fast: 1/4 with 64, then 1/2 with 32).
    """

    def __init__(self, config: DeepPrunerConfig) -> None:
        super().__init__()
        fast = config.variant == "fast"
        self.fast = fast
        self.firstconv = nn.Sequential(conv_bn(3, 32, 3, stride=2), conv_bn(32, 32, 3), conv_bn(32, 32, 3))
        self.layer1 = _stage(32, 32, 3, 1)
        self.layer2 = _stage(32, 64, 16, 2)
        # Best dilates the last stage to widen the receptive field at 1/4; Fast strides to 1/8 instead.
        self.layer3 = _stage(64, 128, 3, 2 if fast else 1)
        self.layer4 = _stage(128, 128, 3, 1, dilation=1 if fast else 2)
        # Pooling windows in pixels of the SPP level; the 64 window (Best only) sets the 256 minimum size.
        self.pool_sizes = (32, 16, 8) if fast else (64, 32, 16, 8)
        for index, size in enumerate(self.pool_sizes, start=1 if not fast else 2):
            self.add_module(f"branch{index}", nn.Sequential(nn.AvgPool2d(size, stride=size),
                                                           conv_bn(128, 32, 1)))
        concat_planes = 128 + 128 + 32 * len(self.pool_sizes) if fast else 64 + 128 + 32 * len(self.pool_sizes)
        self.lastconv = nn.Sequential(conv_bn(concat_planes, 128, 3),
                                      nn.Conv2d(128, config.feature_planes, 1, bias=False))

    def _branches(self) -> list[nn.Module]:
        first = 2 if self.fast else 1
        # Concatenation order is finest pooling first, as in the released checkpoints.
        return [getattr(self, f"branch{i}") for i in range(first + len(self.pool_sizes) - 1, first - 1, -1)]

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Embed a normalised (B, 3, H, W) image; see the class docstring for the outputs."""
        half = self.layer1(self.firstconv(image))
        quarter = self.layer2(half)
        deep = self.layer3(quarter)
        skip = self.layer4(deep)
        size = skip.shape[-2:]
        parts = [deep if self.fast else quarter, skip]
        del deep, skip  # the concatenation below is the feature net's memory peak
        parts += [F.interpolate(branch(parts[1]), size=size, mode="bilinear", align_corners=False)
                  for branch in self._branches()]
        stacked = torch.cat(parts, dim=1)
        del parts
        matching = self.lastconv(stacked)
        if self.fast:
            return matching, quarter, half
        return matching, half
