"""Looking up right-image features at left-pixel disparities (integer, clamped at the border).

Both PatchMatch evaluation and the sparse cost volumes read the right feature map at column
``x - d`` for each left pixel ``x`` and disparity sample ``d``.  The column is clamped to the
image and truncated to an integer, exactly as the released models were trained; the cost
volumes additionally zero the features of samples that fall outside the right image.
"""

from __future__ import annotations

import torch


def right_columns(disparity: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer right-image columns for (B, S, H, W) disparities, and the in-image mask.

    Returns ``(index, inside)``: ``index = trunc(clamp(x - d, 0, width - 1))`` as int64 and a
    boolean mask that is false where ``x - d`` lies outside ``[0, width - 1]``.
    """
    x = torch.arange(width, device=disparity.device, dtype=disparity.dtype)
    column = x - disparity
    inside = (column >= 0) & (column <= width - 1)
    return column.clamp(0, width - 1).long(), inside


def warp_right(right: torch.Tensor, disparity: torch.Tensor, zero_outside: bool = True) -> torch.Tensor:
    """Right features (B, C, H, W) sampled at each of S disparities (B, S, H, W) -> (B, C, S, H, W)."""
    b, c, h, w = right.shape
    s = disparity.shape[1]
    index, inside = right_columns(disparity.float(), w)
    source = right.unsqueeze(2).expand(b, c, s, h, w)
    warped = torch.gather(source, 4, index.unsqueeze(1).expand(b, c, s, h, w))
    if zero_outside:
        warped = warped * inside.unsqueeze(1).to(warped.dtype)
    return warped


def correlation(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """Channel-mean inner product <f_left(x), f_right(x - d)> for every sample -> (B, S, H, W).

    Border columns are clamped, not zeroed (PatchMatch evaluation semantics).
    """
    warped = warp_right(right, disparity, zero_outside=False)
    return torch.mean(left.unsqueeze(2) * warped, dim=1)
