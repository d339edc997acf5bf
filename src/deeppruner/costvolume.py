"""Sparse cost volumes: features of both views at a few disparity samples per pixel."""

from __future__ import annotations

import torch

from .warping import warp_right


def sparse_cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                       *extras: torch.Tensor, reference: bool = False) -> torch.Tensor:
    """Concatenation volume (B, 2C + 1 + sum(extras' C), S, H, W) over S disparity samples.

    Channels are the left features, the right features warped by each sample (zero where the
    sample points outside the right image), the sample disparity itself, then each of
    ``extras`` (B, C_e, H, W), repeated along the sample axis.  ``samples`` is (B, S, H, W).

    The default implementation writes every part straight into one preallocated volume (in
    ``channels_last_3d`` layout when ``left`` is channels-last, for the 3D convolutions that
    follow); ``reference=True`` is the plain expand-and-concatenate version.
    """
    b, c, h, w = left.shape
    s = samples.shape[1]
    samples = samples.to(left.dtype)
    if reference:
        parts = [left.unsqueeze(2).expand(b, c, s, h, w), warp_right(right, samples, reference=True),
                 samples.unsqueeze(1)]
        parts += [e.unsqueeze(2).expand(-1, -1, s, -1, -1) for e in extras]
        return torch.cat(parts, dim=1)
    planes = 2 * c + 1 + sum(e.shape[1] for e in extras)
    channels_last = left.dim() == 4 and left.is_contiguous(memory_format=torch.channels_last) \
        and not left.is_contiguous()
    layout = torch.channels_last_3d if channels_last else torch.contiguous_format
    volume = torch.empty(b, planes, s, h, w, dtype=left.dtype, device=left.device, memory_format=layout)
    volume[:, :c] = left.unsqueeze(2)
    warp_right(right, samples, out=volume[:, c:2 * c])
    volume[:, 2 * c] = samples
    start = 2 * c + 1
    for e in extras:
        volume[:, start:start + e.shape[1]] = e.unsqueeze(2)
        start += e.shape[1]
    return volume
