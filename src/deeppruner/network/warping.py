"""Looking up right-image features at left-pixel disparities (integer, clamped at the border).

Both PatchMatch evaluation and the sparse cost volumes read the right feature map at column
``x - d`` for each left pixel ``x`` and disparity sample ``d``.  The column is clamped to the
image and truncated to an integer, exactly as the released models were trained; the cost
volumes additionally zero the features of samples that fall outside the right image.

Every function has two implementations with the same results: ``reference=True`` is the plain
one (a gather from the right features expanded over the samples, then a mask multiply), kept
so the optimised code can always be checked and timed against it.  The default avoids the
extra (B, C, S, H, W) passes: outside samples read an appended zero column instead of being
masked, correlations never build the warped volume, and :class:`CorrelationVolume` scores
every integer offset once so that all PatchMatch evaluations become a cheap gather.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def right_columns(disparity: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer right-image columns for (B, S, H, W) disparities, and the in-image mask.

    Returns ``(index, inside)``: ``index = trunc(clamp(x - d, 0, width - 1))`` as int64 and a
    boolean mask that is false where ``x - d`` lies outside ``[0, width - 1]``.
    """
    x = torch.arange(width, device=disparity.device, dtype=disparity.dtype)
    column = x - disparity
    inside = (column >= 0) & (column <= width - 1)
    return column.clamp(0, width - 1).long(), inside


def warp_right(right: torch.Tensor, disparity: torch.Tensor, zero_outside: bool = True,
               reference: bool = False, out: torch.Tensor | None = None) -> torch.Tensor:
    """Right features (B, C, H, W) sampled at each of S disparities (B, S, H, W) -> (B, C, S, H, W).

    ``out`` (optional, any strides, e.g. a channel slice of a larger volume) receives the
    result without an intermediate copy; it is ignored by the reference implementation.
    """
    b, c, h, w = right.shape
    s = disparity.shape[1]
    index, inside = right_columns(disparity.float(), w)
    if reference:
        source = right.unsqueeze(2).expand(b, c, s, h, w)
        warped = torch.gather(source, 4, index.unsqueeze(1).expand(b, c, s, h, w))
        if zero_outside:
            warped = warped * inside.unsqueeze(1).to(warped.dtype)
        if out is not None:
            out.copy_(warped)
            return out
        return warped
    if zero_outside:
        # Outside samples read an all-zero column appended on the right: no mask pass needed.
        right = F.pad(right, (0, 1))
        index = index.masked_fill_(~inside, w)
    source = right.unsqueeze(2).expand(b, c, s, h, right.shape[-1])
    index = index.unsqueeze(1).expand(b, c, s, h, w)
    if out is None:
        return torch.gather(source, 4, index)
    if torch.is_grad_enabled() and right.requires_grad:
        # gather(out=...) is not differentiable; a copy into ``out`` is.
        return out.copy_(torch.gather(source, 4, index))
    return torch.gather(source, 4, index, out=out)


def correlation(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor,
                reference: bool = False) -> torch.Tensor:
    """Channel-mean inner product <f_left(x), f_right(x - d)> for every sample -> (B, S, H, W).

    Border columns are clamped, not zeroed (PatchMatch evaluation semantics).  The default
    implementation gathers one (B, C, H, W) map per sample instead of the whole warped volume.
    """
    if reference:
        warped = warp_right(right, disparity, zero_outside=False, reference=True)
        return torch.mean(left.unsqueeze(2) * warped, dim=1)
    b, c, h, w = right.shape
    index, _ = right_columns(disparity.float(), w)
    scores = torch.empty(disparity.shape, dtype=torch.result_type(left, right), device=left.device)
    for s in range(index.shape[1]):
        warped = torch.gather(right, 3, index[:, s:s + 1].expand(b, c, h, w))
        scores[:, s] = torch.mean(left * warped, dim=1)
    return scores


class CorrelationVolume:
    """Correlations of every integer column offset ``0..max_offset``, for repeated lookups.

    PatchMatch evaluates many fractional disparities per pixel, but after the integer
    truncation only ``x - column`` matters, and it lies in ``[0, max_offset]`` whenever the
    disparities lie in ``[0, max_offset]``.  Building the (B, max_offset + 1, H, W) volume once
    costs ``max_offset + 1`` channel products; each lookup is then a gather of (B, S, H, W),
    with the same values as :func:`correlation`.  Lookups whose offsets fall outside the
    volume (disparities beyond the range) fall back to :func:`correlation`.
    """

    def __init__(self, left: torch.Tensor, right: torch.Tensor, max_offset: int, method: str = "exact") -> None:
        """``method`` ``"exact"`` reproduces :func:`correlation` bit for bit; ``"matmul"`` computes
        each row's correlations as one matrix product (faster, float-rounding differences)."""
        if max_offset < 0:
            raise ValueError(f"max_offset must be non-negative, got {max_offset}")
        if method not in ("exact", "matmul"):
            raise ValueError(f"method must be 'exact' or 'matmul', got {method!r}")
        b, c, h, w = left.shape
        # x - column never exceeds x <= w - 1, so larger offsets would never be read.
        max_offset = min(max_offset, w - 1)
        self.left, self.right, self.max_offset = left, right, max_offset
        # right_padded[..., x + max_offset - o] is the right column x - o, clamped at 0.
        right_padded = torch.cat((right[..., :1].expand(b, c, h, max_offset), right), dim=3)
        build = self._by_matmul if method == "matmul" else self._by_windows
        self.volume = build(left, right_padded, max_offset + 1)
        self._x = torch.arange(w, device=left.device)

    @staticmethod
    def _by_windows(left: torch.Tensor, right_padded: torch.Tensor, k: int) -> torch.Tensor:
        b, c, h, w = left.shape
        # Row-major copies (1/S of a cost volume): the unfolded windows run much faster on them
        # than on channels-last features.
        left, right_padded = left.contiguous(), right_padded.contiguous()
        volume = torch.empty(b, k, h, w, dtype=torch.result_type(left, right_padded), device=left.device)
        # One unfold gives all offsets of a row at once; rows go in chunks to bound the temporary.
        windows = right_padded.unfold(3, k, 1)
        rows = max(1, (1 << 22) // max(1, c * w * k))
        for top in range(0, h, rows):
            part = torch.mean(left[:, :, top:top + rows].unsqueeze(-1) * windows[:, :, top:top + rows], dim=1)
            volume[:, :, top:top + rows] = part.flip(-1).permute(0, 3, 1, 2)
        return volume

    @staticmethod
    def _by_matmul(left: torch.Tensor, right_padded: torch.Tensor, k: int) -> torch.Tensor:
        b, c, h, w = left.shape
        # products[r, x, j] = <left(x), right_padded(j)> for every row r; the wanted offsets are
        # the band j = x + max_offset - o, read as a strided view (row stride + 1 walks x and j).
        rows = left.permute(0, 2, 3, 1).reshape(b * h, w, c)
        cols = right_padded.permute(0, 2, 1, 3).reshape(b * h, c, right_padded.shape[-1])
        products = torch.bmm(rows, cols)
        band = products.as_strided((b * h, w, k), (products.stride(0), products.stride(1) + 1, 1))
        volume = band.flip(-1).div(c)
        return volume.view(b, h, w, k).permute(0, 3, 1, 2).contiguous()

    def __call__(self, disparity: torch.Tensor) -> torch.Tensor:
        """Correlation at (B, S, H, W) disparities, as :func:`correlation` computes it."""
        # right_columns without its in-image mask (correlations clamp, they do not mask).
        w = self.volume.shape[-1]
        column = (self._x.to(torch.float32) - disparity.float()).clamp_(0, w - 1).long()
        offset = torch.sub(self._x, column, out=column)
        if offset.numel():
            low, high = torch.aminmax(offset)
            if int(high) > self.max_offset or int(low) < 0:
                return correlation(self.left, self.right, disparity)
        return torch.gather(self.volume, 1, offset)
