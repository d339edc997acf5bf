"""Cost aggregation (paper section 3.3): a 3D hourglass over the pruned sample volume."""

from __future__ import annotations

import torch
from torch import nn

from .layers import Hourglass3d, soft_argmax
from .pruning import bottleneck


class CostAggregator(nn.Module):
    """Regress a disparity from a sparse cost volume by soft-argmax over its samples.

    ``forward`` returns ``(disparity, logits)``: (B, 1, H, W) in pixels of the cost-volume
    level and the (B, S, H, W) per-sample scores, which guide the refinement.
    """

    def __init__(self, volume_planes: int, planes: int = 16) -> None:
        super().__init__()
        self.stem = bottleneck(volume_planes, planes)
        self.hourglass = Hourglass3d(planes, output_skip=True)

    def forward(self, volume: torch.Tensor, samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Aggregate a (B, C, S, H, W) volume built at (B, S, H, W) sample disparities."""
        logits = self.hourglass(self.stem(volume))
        return soft_argmax(logits, samples.to(logits.dtype)), logits
