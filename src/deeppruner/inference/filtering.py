"""Edge-aware weighted median filtering of a disparity map, guided by the left image.

A stereo network's map is blurred across depth edges (bilinear upsampling from 1/4 or 1/8
resolution mixes foreground and background) and noisy in flat regions.  A weighted median
over a window, with each neighbour weighted by its colour similarity to the centre pixel and by
its confidence, snaps an edge pixel to the side whose colour it shares and replaces outliers by
a value the neighbourhood agrees on; unlike a weighted mean it never invents a disparity in
between two surfaces.  This is the classical post-process of local stereo matchers (Ma et al.,
"Constant time weighted median filtering for stereo matching", ICCV 2013, among others).

Several maps of the same view (the parts of a combined model, :mod:`.combine`) can be filtered
*jointly* (``--filter joint``): the maps' window values are candidates of one median, each
weighted by its own confidence (by default the maps share the window like a checkerboard, so
two maps hold as many candidates as one), and each map's candidates may carry a prior weight
(``map_weights``: one network's confidence ranges may be narrower than another's for the same
errors).  Where the two networks disagree the neighbourhood's majority then decides between
them, instead of the per-pixel pick by the narrower range alone (measured in
``benchmarks/NOTES_train.md``).

Layout: ``disparity`` and ``uncertainty`` are (B, M, H, W) in input pixels, M >= 1 maps of the
left view; ``image`` is (B, 3, H, W) with 8-bit values (0-255), so ``sigma_color`` is in grey
levels.

The median is found without sorting (a sort of K candidates per pixel costs several times
more on a CPU): a bisection on the disparity value, ``iterations`` halvings of each pixel's
candidate range, ending on the smallest candidate of positive weight above the lower bound, so
the output is always one of the window's own disparities and within the last interval's width
of the exact weighted median.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["FINAL_MEDIAN", "MedianFilterConfig", "filter_disparity", "weighted_median_filter"]

MedianOf = Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]
"""(candidates (K, h, w), weights (K, h, w), iterations) -> weighted median (h, w)."""


@dataclass(frozen=True)
class MedianFilterConfig:
    """Settings of :func:`weighted_median_filter` (defaults chosen on synthetic validation sets).

    * ``radius``, ``step``: the window is every ``step``-th pixel from the centre out to
      ``radius`` px in x and y (12 and 3: 9 x 9 = 81 neighbours over a 25 x 25 px area).
    * ``sigma_color``: Gaussian width of the colour weight (sum of squared RGB differences).
    * ``sigma_uncertainty``: a neighbour's weight is multiplied by exp(-uncertainty / this), so
      pixels with a narrow confidence range count more; ``None`` ignores the uncertainty.
    * ``iterations``: bisection steps (the output is exact once an interval holds one candidate).
    * ``tile_rows``: rows processed at once (bounds memory at K x tile_rows x W floats).
    * ``interleave``: with M > 1 maps, deal the window to them like a checkerboard (map k takes
      the grid offsets (i, j) with (i + j) mod M = k, every map its centre), so M maps hold
      about as many candidates as one; ``False`` gives every map the whole window (M times the
      candidates).
    """

    radius: int = 12
    step: int = 3
    sigma_color: float = 25.0
    sigma_uncertainty: float | None = 10.0
    iterations: int = 10
    tile_rows: int = 32
    interleave: bool = True

    def __post_init__(self) -> None:
        if self.radius < 0 or self.step < 1 or self.iterations < 1 or self.tile_rows < 1:
            raise ValueError(f"MedianFilterConfig: radius >= 0, step, iterations and tile_rows >= 1 "
                             f"needed, got {self}")
        if self.sigma_color <= 0 or (self.sigma_uncertainty is not None and self.sigma_uncertainty <= 0):
            raise ValueError(f"MedianFilterConfig: sigmas must be > 0, got {self}")

    @property
    def offsets(self) -> list[tuple[int, int]]:
        """(dy, dx) of the window's neighbours: multiples of ``step``, the centre included."""
        n, s = self.radius // self.step, self.step
        return [(i * s, j * s) for i in range(-n, n + 1) for j in range(-n, n + 1)]

    def offsets_of_map(self, index: int, maps: int) -> list[tuple[int, int]]:
        """The offsets map ``index`` of ``maps`` contributes (all of them for one map or without
        ``interleave``; else its checkerboard share and the centre), in :attr:`offsets` order."""
        if maps == 1 or not self.interleave:
            return self.offsets
        s = self.step
        return [(dy, dx) for dy, dx in self.offsets
                if (dy // s + dx // s) % maps == index or (dy, dx) == (0, 0)]


FINAL_MEDIAN = MedianFilterConfig(radius=4, step=1, sigma_uncertainty=None)
"""The small colour-weighted median (every pixel of a 9 x 9 window) that ends ``--planes auto``,
after the plane stage: it removes the isolated wrong pixels the fusion's per-pixel choice and the
planes' seams leave.  On the validation sets it lowered the fused default's EPE by 0.087 px
(version 1, 100 pairs; every pair better) and 0.132 px (version 2, 300 pairs), bad-2 by 0.48 and
0.64 points (``benchmarks/NOTES_train.md``, session of 2026-12-25 13:33 UTC)."""


def _shifted(padded: torch.Tensor, offsets: list[tuple[int, int]], r: int, h: int, w: int) -> torch.Tensor:
    """(K, C, h, w) views of a (C, h + 2r, w + 2r) tensor at each offset, stacked."""
    return torch.stack([padded[:, r + dy:r + dy + h, r + dx:r + dx + w] for dy, dx in offsets])


def _colour_distances(padded: torch.Tensor, centre: torch.Tensor, offsets: list[tuple[int, int]],
                      r: int) -> torch.Tensor:
    """(K, h, w) sums over the channels of the squared differences between ``centre`` (C, h, w)
    and a (C, h + 2r, w + 2r) image at each offset, one offset at a time: a stack of all the
    shifted images (K x C values a pixel) cost more in copies than the arithmetic."""
    _, h, w = centre.shape
    out = centre.new_empty((len(offsets), h, w))
    difference = torch.empty_like(centre)
    for k, (dy, dx) in enumerate(offsets):
        torch.sub(padded[:, r + dy:r + dy + h, r + dx:r + dx + w], centre, out=difference)
        torch.sum(difference.square_(), 0, out=out[k])
    return out


def _median_tile(cands: torch.Tensor, weights: torch.Tensor, iterations: int) -> torch.Tensor:
    """Weighted (lower) median over dim 0 of (K, h, w) candidates: bisection on the value.

    The masks are written as 0/1 floats into one buffer and multiplied, never ``torch.where``
    over the candidates: the same sums and the same minimum, about 3x faster on the CPU, where
    ``where`` and float products with bool tensors take a slow path."""
    half = weights.sum(0) * 0.5
    # lo stays below the median (weight at or below lo < half), hi at or above it.
    lo = cands.amin(0) - 1e-3
    hi = cands.amax(0)
    mask = torch.empty_like(cands)
    for _ in range(iterations):
        mid = (lo + hi) * 0.5
        torch.le(cands, mid, out=mask)
        above = mask.mul_(weights).sum(0) >= half
        hi = torch.where(above, mid, hi)
        lo = torch.where(above, lo, mid)
    # Weight moved from below lo to at or above half within (lo, hi], so a candidate of positive
    # weight lies there; a weightless one (an underflowed exp) must never be picked.  The others
    # are lifted by the largest float (to it, or to inf), above every disparity.
    excluded = torch.le(cands, lo.unsqueeze(0), out=mask)
    excluded.add_(torch.le(weights, 0, out=torch.empty_like(weights)))
    return excluded.mul_(torch.finfo(cands.dtype).max).add_(cands).amin(0)


def weighted_median_filter(disparity: torch.Tensor, image: torch.Tensor,
                           uncertainty: torch.Tensor | None = None,
                           config: MedianFilterConfig = MedianFilterConfig(),
                           median_of: MedianOf = _median_tile,
                           map_weights: Sequence[float] | None = None) -> torch.Tensor:
    """Colour- and confidence-weighted median of ``disparity`` (B, M, H, W) over a window.

    Each of the M maps contributes its window's values as candidates (M = 1: the usual filter;
    ``config.interleave`` shares one window among the maps).
    ``image`` (B, 3, H, W, values 0-255) guides the weights; ``uncertainty`` (B, M, H, W, px),
    when given and ``config.sigma_uncertainty`` is set, down-weights unsure candidates;
    ``map_weights`` (M positive numbers, default all 1) multiplies every candidate of map k by
    the k-th (only their ratios matter, so one map ignores it).  Borders
    replicate the edge pixels.  Returns a (B, 1, H, W) float32 map whose every value is a
    disparity of the input windows (never an average), on the input's device.  ``median_of``
    finds each tile's median over the candidates, map by map, each in
    :meth:`MedianFilterConfig.offsets_of_map` order (the bisection;
    ``benchmarks/filter_bench.py`` times a sort there).
    """
    if disparity.dim() != 4 or disparity.shape[1] < 1:
        raise ValueError(f"disparity must be (B, M, H, W) with M >= 1 maps, got {tuple(disparity.shape)}")
    b, m, h, w = disparity.shape
    if image.shape != (b, 3, h, w):
        raise ValueError(f"image must be (B, 3, H, W) = {(b, 3, h, w)}, got {tuple(image.shape)}")
    use_unc = uncertainty is not None and config.sigma_uncertainty is not None
    if use_unc and uncertainty.shape != disparity.shape:  # type: ignore[union-attr]
        raise ValueError(f"uncertainty must have the disparity's shape {tuple(disparity.shape)}, "
                         f"got {tuple(uncertainty.shape)}")  # type: ignore[union-attr]
    if map_weights is not None and (len(map_weights) != m or not all(math.isfinite(x) and x > 0
                                                                     for x in map_weights)):
        raise ValueError(f"map_weights must be {m} finite positive numbers (one per map), got {tuple(map_weights)}")
    map_logw = [0.0] * m if map_weights is None else [math.log(x) for x in map_weights]
    r, offsets = config.radius, config.offsets
    per_map = [config.offsets_of_map(k, m) for k in range(m)]
    # Each map's rows of the window's colour weights, which every map shares (computed once).
    position = {o: n for n, o in enumerate(offsets)}
    rows_of = [torch.tensor([position[o] for o in share], device=disparity.device) for share in per_map]
    pad = (r, r, r, r)
    disp_p = F.pad(disparity.float(), pad, mode="replicate")
    img_p = F.pad(image.float(), pad, mode="replicate")
    unc_p = F.pad(uncertainty.float(), pad, mode="replicate") if use_unc else None  # type: ignore[union-attr]
    colour_scale = -1.0 / (2.0 * config.sigma_color ** 2)
    out = torch.empty((b, 1, h, w), dtype=torch.float32, device=disparity.device)
    for i in range(b):
        for y0 in range(0, h, config.tile_rows):
            th = min(h, y0 + config.tile_rows) - y0
            rows = slice(y0, y0 + th + 2 * r)
            centre = img_p[i, :, y0 + r:y0 + r + th, r:r + w]
            colour_logw = _colour_distances(img_p[i, :, rows], centre, offsets, r).mul_(colour_scale)
            cands, logws = [], []
            for k, share in enumerate(per_map):
                cands.append(_shifted(disp_p[i, k:k + 1, rows], share, r, th, w)[:, 0])
                # One map uses the weights in place; several take copies of their rows.
                logw = colour_logw if m == 1 else colour_logw.index_select(0, rows_of[k])
                if unc_p is not None:
                    unc = _shifted(unc_p[i, k:k + 1, rows], share, r, th, w)[:, 0]
                    logw.sub_(unc / config.sigma_uncertainty)
                if m > 1 and map_logw[k] != 0.0:
                    logw.add_(map_logw[k])
                logws.append(logw)
            cand, logw = (cands[0], logws[0]) if m == 1 else (torch.cat(cands), torch.cat(logws))
            # Relative weights only matter: scaled so the largest is 1, none underflows to all-zero.
            logw.sub_(logw.amax(0, keepdim=True))
            out[i, 0, y0:y0 + th] = median_of(cand, logw.exp_(), config.iterations)
    return out


def filter_disparity(disparity: np.ndarray, left_rgb: np.ndarray, uncertainty: np.ndarray | None = None,
                     config: MedianFilterConfig = MedianFilterConfig(), device: str = "cpu",
                     map_weights: Sequence[float] | None = None) -> np.ndarray:
    """:func:`weighted_median_filter` on numpy maps: HxW disparity and uncertainty (px), or MxHxW
    for M maps filtered jointly (with ``map_weights``, one prior weight per map), and the HxWx3
    uint8 left image; returns the filtered float32 HxW disparity (computed on ``device``)."""
    def maps(a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.array(a, dtype=np.float32)).to(device)
        return t[None, None] if t.dim() == 2 else t[None]

    image = torch.from_numpy(np.array(left_rgb, dtype=np.float32)).to(device).permute(2, 0, 1)[None]
    with torch.inference_mode():
        unc = None if uncertainty is None else maps(uncertainty)
        out = weighted_median_filter(maps(disparity), image, unc, config, map_weights=map_weights)
    return out[0, 0].cpu().numpy()
