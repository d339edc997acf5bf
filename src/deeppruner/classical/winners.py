"""Disparities from summed matching costs: a running winner-take-all over disparity planes
(:class:`RunningWinners`), its sub-pixel refinement, the left-right check and the fill of the
pixels failing it.  Used by :mod:`.sgm`; costs are (H, D, W), maps (H, W), disparities in pixels.
"""

from __future__ import annotations

import torch

__all__ = ["RunningWinners", "check_against_right", "fill_from_background", "left_right_difference",
           "subpixel_winners"]


class RunningWinners:
    """A running winner-take-all over integer disparity planes of an (H, W) map.  Each pixel
    keeps its best cost and that cost's disparity packed into one integer, ``cost * 2 ** bits +
    d``, so one minimum keeps the smaller cost and, among equal costs, the smaller disparity, as
    ``argmin`` does (a comparison mask and a masked fill cost several times more a plane).  A
    plane may cover the first columns only (the right view's, whose matches run out at the right)."""

    def __init__(self, shape: tuple[int, int], dtype: torch.dtype, d_count: int) -> None:
        if dtype.is_floating_point:
            raise TypeError(f"RunningWinners: integer costs are required, got {dtype}")
        self.bits = max(1, (d_count - 1).bit_length())
        packed = torch.int32 if torch.iinfo(dtype).bits - 1 + self.bits <= 31 else torch.int64
        self.key = torch.full(shape, torch.iinfo(packed).max, dtype=packed)
        self._scratch = torch.empty(shape, dtype=packed)

    def offer(self, plane: torch.Tensor, d: int) -> None:
        """Take disparity ``d``'s (H, W') costs where they beat the best so far (W' <= W)."""
        columns = plane.shape[1]
        key, candidate = self.key[:, :columns], self._scratch[:, :columns]
        candidate.copy_(plane)
        candidate.mul_(1 << self.bits).add_(d)
        torch.minimum(key, candidate, out=key)

    def merge(self, other: RunningWinners) -> None:
        """Take the winners of ``other``, kept over another set of disparities, where they beat these."""
        torch.minimum(self.key, other.key, out=self.key)

    @property
    def index(self) -> torch.Tensor:
        """(H, W) int64 winning disparities."""
        return (self.key & ((1 << self.bits) - 1)).long()


def subpixel_winners(total: torch.Tensor, win: torch.Tensor) -> torch.Tensor:
    """The (H, W) winners ``win`` of (H, D, W) costs, refined by a parabola through the neighbours."""
    d = total.shape[1]
    inner = win.clamp(1, d - 2)
    c0 = total.gather(1, inner[:, None])[:, 0].float()
    cm = total.gather(1, (inner - 1)[:, None])[:, 0].float()
    cp = total.gather(1, (inner + 1)[:, None])[:, 0].float()
    curvature = cm - 2 * c0 + cp
    offset = torch.where(curvature > 0, (cm - cp) / (2 * curvature.clamp_min(1e-6)), torch.zeros_like(c0))
    offset = torch.where((win == inner), offset.clamp(-0.5, 0.5), torch.zeros_like(offset))
    return win.float() + offset


def left_right_difference(total: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """``|d_left(x) - d_right(x - d_left(x))|`` (H, W) px, the right view's winners read from the
    left view's (H, D, W) integer summed costs along ``x_left = x_right + d``; ``D`` where ``x -
    d`` leaves the image."""
    h, d_count, w = total.shape
    right = RunningWinners((h, w), total.dtype, d_count)
    for d in range(min(d_count, w)):
        right.offer(total[:, d, d:], d)
    return check_against_right(disparity, right.index, d_count)


def check_against_right(disparity: torch.Tensor, right_winners: torch.Tensor, d_count: int) -> torch.Tensor:
    """:func:`left_right_difference` of the (H, W) ``disparity`` from the right view's (H, W)
    integer winners, ``d_count`` where ``x - d`` leaves the image."""
    w = disparity.shape[1]
    column = torch.arange(w).view(1, w) - disparity.round().long()
    inside = column >= 0
    back = right_winners.gather(1, column.clamp_min(0)).to(disparity.dtype)
    return torch.where(inside, (disparity - back).abs(), torch.full_like(disparity, float(d_count)))


def fill_from_background(disparity: torch.Tensor, invalid: torch.Tensor) -> torch.Tensor:
    """(H, W) ``disparity`` with ``invalid`` pixels set, row by row, to the smaller of the nearest
    valid values left and right of them: holes are mostly occlusions, which belong to the farther
    surface.  Rows without a valid pixel become 0."""
    h, w = disparity.shape
    column = torch.arange(w).expand(h, w)
    ok = ~invalid
    left_idx = torch.where(ok, column, torch.full_like(column, -1)).cummax(1).values
    right_idx = torch.where(ok, column, torch.full_like(column, w)).flip(1).cummin(1).values.flip(1)
    inf = torch.full_like(disparity, float("inf"))
    left_val = torch.where(left_idx >= 0, disparity.gather(1, left_idx.clamp(0, w - 1)), inf)
    right_val = torch.where(right_idx < w, disparity.gather(1, right_idx.clamp(0, w - 1)), inf)
    filled = torch.where(ok, disparity, torch.minimum(left_val, right_val))
    return torch.where(torch.isfinite(filled), filled, torch.zeros_like(filled))
