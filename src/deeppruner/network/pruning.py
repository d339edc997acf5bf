"""Confidence range prediction (paper section 3.2): prune each pixel's search range.

From the PatchMatch particles, a 3D encoder-decoder predicts a lower and an upper disparity
bound per pixel.  The two bounds come from two instances of one :class:`BoundHead`; their
difference is the model's uncertainty.  :func:`stretch_range` then widens ranges that are
narrower than the number of samples the next stage draws, and :func:`uniform_samples` is the
uniform post-CRP sampler.
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import Hourglass3d, conv_bn, conv_bn_3d, conv_relu, full_precision, soft_argmax


def bottleneck(in_planes: int, out_planes: int) -> nn.Sequential:
    """Four 3D conv layers that squeeze a concatenation volume to ``out_planes`` channels."""
    return nn.Sequential(
        nn.Sequential(conv_bn_3d(in_planes, 64), conv_bn_3d(64, 32)),
        nn.Sequential(conv_bn_3d(32, 32), conv_bn_3d(32, out_planes)),
    )


class BoundHead(nn.Module):
    """One side of the confidence range: an hourglass scoring the samples, soft-argmax, 5x5 convs.

    ``forward`` returns ``(bound, features, raw_bound, raw_features)``: the bound (B, 1, H, W)
    and the per-sample features (B, S, H, W) after their 5x5 convolutions, and the same two
    before them.  The features are passed on to the cost aggregation.
    """

    def __init__(self, planes: int, sample_count: int) -> None:
        super().__init__()
        self.hourglass = Hourglass3d(planes, output_skip=False)
        self.bound_conv = conv_relu(1, 1, 5)
        self.feature_conv = conv_bn(sample_count, sample_count, 5, act="lrelu", bias=True)

    def forward(self, volume: torch.Tensor, samples: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Bound and features from a bottleneck volume (B, C, S, H, W) and its samples (B, S, H, W)."""
        logits = self.hourglass(volume)
        raw_bound = soft_argmax(logits, samples)
        with full_precision(raw_bound):
            bound = self.bound_conv(raw_bound)
        return bound, self.feature_conv(logits), raw_bound, logits


class ConfidenceRangePredictor(nn.Module):
    """Lower and upper disparity bounds from a sparse cost volume of PatchMatch samples."""

    def __init__(self, volume_planes: int, planes: int, sample_count: int) -> None:
        super().__init__()
        self.stem = bottleneck(volume_planes, planes)
        self.lower = BoundHead(planes, sample_count)
        self.upper = BoundHead(planes, sample_count)

    def forward(self, volume: torch.Tensor, samples: torch.Tensor
                ) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
        """Return the outputs of :meth:`BoundHead.forward` for the lower and the upper head."""
        squeezed = self.stem(volume)
        return self.lower(squeezed, samples), self.upper(squeezed, samples)


def stretch_range(lower: torch.Tensor, upper: torch.Tensor, sample_count: int,
                  max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Order the bounds and widen ranges narrower than ``sample_count`` pixels.

    A narrow range is first extended downwards by half the missing width, then the upper
    bound is placed so that the (clamped) range spans ``sample_count``, all within
    ``[0, max_disparity]``.  This reproduces the released models, including that the upper
    bound is computed from the already clamped lower bound.
    """
    low = torch.min(lower, upper)
    high = torch.max(lower, upper)
    new_low = torch.clamp(low - torch.clamp(sample_count - high + low, min=0) / 2.0, min=0, max=max_disparity)
    new_high = torch.clamp(high + torch.clamp(sample_count - high + new_low, min=0), min=0, max=max_disparity)
    return new_low, new_high


def uniform_samples(lower: torch.Tensor, upper: torch.Tensor, count: int) -> torch.Tensor:
    """``count`` evenly spaced interior samples of each (B, 1, H, W) range -> (B, count, H, W)."""
    step = (upper - lower) / (count + 1)
    index = torch.arange(1.0, count + 1, 1, device=lower.device, dtype=lower.dtype).view(count, 1, 1)
    return lower + step * index


def with_range_ends(samples: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Add floor(lower) and ceil(upper) to the samples and truncate all to whole pixels.

    The truncation is part of the released models: cost volumes are built at integer
    disparities.  Returns an integer (int64) tensor (B, S + 2, H, W).
    """
    return torch.cat((torch.floor(lower), samples, torch.ceil(upper)), dim=1).long()
