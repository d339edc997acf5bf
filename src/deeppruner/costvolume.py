"""Sparse cost volumes: features of both views at a few disparity samples per pixel."""

from __future__ import annotations

import torch

from .warping import warp_right


def sparse_cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                       *extras: torch.Tensor) -> torch.Tensor:
    """Concatenation volume (B, 2C + 1 + sum(extras' C), S, H, W) over S disparity samples.

    Channels are the left features, the right features warped by each sample (zero where the
    sample points outside the right image), the sample disparity itself, then each of
    ``extras`` (B, C_e, H, W), repeated along the sample axis.  ``samples`` is (B, S, H, W).
    """
    b, c, h, w = left.shape
    s = samples.shape[1]
    samples = samples.to(left.dtype)
    parts = [left.unsqueeze(2).expand(b, c, s, h, w), warp_right(right, samples), samples.unsqueeze(1)]
    parts += [e.unsqueeze(2).expand(-1, -1, s, -1, -1) for e in extras]
    return torch.cat(parts, dim=1)
