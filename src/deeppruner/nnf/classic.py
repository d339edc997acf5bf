"""The classic PatchMatch of Barnes et al. (2009), vectorised with torch: the reference for
:func:`deeppruner.nnf.patch_match_2d`.

* Random initialisation: every pixel of A points at a uniformly drawn pixel of B.
* Patch distance: sum of squared differences over the ``k x k`` patch (B's image replicated
  beyond its border), scored as ``<a, b> - |b|^2 / 2``, which orders candidates exactly as
  ``-SSD / 2`` does since ``|a|^2`` is the same for every candidate of a pixel.
* Propagation alternates direction: even iterations try the left and upper neighbours' offsets,
  odd iterations the right and lower ones.
* Random search: ``v0 + w 2^-i R_i`` for every radius down to one pixel, ``v0`` the offset after
  propagation and ``R_i`` uniform in ``[-1, 1]^2`` (the paper's alpha = 1/2); all radii are tried
  at once since the candidates only depend on ``v0``, and the best one is kept if it improves.

Two schedules for the per-iteration update (``schedule``):

``"scanline"`` (default)
    Exactly the sequential scan order of the paper, vectorised over anti-diagonals: the left
    and upper neighbours of every pixel on the diagonal ``x + y = d`` lie on diagonal ``d - 1``,
    so a whole diagonal is updated at once and a good offset still travels across the entire
    image within one iteration.  H + W - 1 small vectorised steps per iteration.
``"jacobi"``
    Every pixel is updated in parallel from the previous iteration's field (one vectorised step
    per iteration), as in the GPU variants of PatchMatch; information then spreads by one pixel
    per iteration only, so it needs many more iterations.
"""

from __future__ import annotations

from typing import Callable

import torch

from .differentiable import NNFResult, _Matcher, dot_ssd_feature_pair, grouped_hard_argmax, search_radii

__all__ = ["classic_patch_match"]


def classic_patch_match(image_a: torch.Tensor, image_b: torch.Tensor, iterations: int = 5,
                        patch_size: int = 7, window: float | None = None, schedule: str = "scanline",
                        generator: torch.Generator | None = None,
                        callback: Callable[[int, NNFResult], None] | None = None) -> NNFResult:
    """Classic (non-differentiable) PatchMatch from image A to image B.

    Args:
        image_a: (B, C, H, W) image to reconstruct.
        image_b: (B, C, Hb, Wb) image to take patches from; may differ in size from A.
        iterations: PatchMatch iterations (propagation + random search over all pixels).
        patch_size: odd side ``k`` of the square patches compared by SSD.
        window: largest random-search radius in pixels; default ``max(Hb, Wb)``.
        schedule: ``"scanline"`` (sequential order, vectorised per anti-diagonal) or
            ``"jacobi"`` (all pixels in parallel), see the module docstring.
        generator: random generator for the initialisation and the random search.
        callback: called as ``callback(iteration, result)`` after every iteration.

    Returns:
        :class:`~deeppruner.nnf.differentiable.NNFResult` with integer offsets, A rebuilt from B's pixels at
        them and ``score = -SSD`` of the kept patch pair.
    """
    if schedule not in ("scanline", "jacobi"):
        raise ValueError(f"schedule must be 'scanline' or 'jacobi', got {schedule!r}")
    if image_a.dim() != 4 or image_b.dim() != 4 or image_a.shape[:2] != image_b.shape[:2]:
        raise ValueError(f"images A {tuple(image_a.shape)} and B {tuple(image_b.shape)} must be "
                         "(B, C, H, W) with the same batch size and channels")
    with torch.no_grad():
        return _run(image_a, image_b, iterations, patch_size, window, schedule, generator, callback)


def _run(image_a: torch.Tensor, image_b: torch.Tensor, iterations: int, patch_size: int,
         window: float | None, schedule: str, generator: torch.Generator | None,
         callback: Callable[[int, NNFResult], None] | None) -> NNFResult:
    b, _, h, w = image_a.shape
    hb, wb = image_b.shape[-2:]
    matcher = _Matcher(*dot_ssd_feature_pair(image_a, image_b, patch_size), image_b)
    radii = search_radii(max(hb, wb) if window is None else window)
    device = image_a.device

    # State as (B, 1, P) fields over the H * W pixels of A, flattened row-major.
    xs, ys = matcher.xs, matcher.ys
    dx = torch.randint(0, wb, (b, 1, h * w), generator=generator, device=device).to(xs.dtype) - xs
    dy = torch.randint(0, hb, (b, 1, h * w), generator=generator, device=device).to(xs.dtype) - ys
    score = matcher.scores(dx.view(b, 1, h, w), dy.view(b, 1, h, w)).view(b, 1, h * w)
    forward_groups = _schedule(h, w, schedule, device)
    backward_groups = forward_groups[::-1]
    for iteration in range(1, iterations + 1):
        forward = iteration % 2 == 1
        step = -1 if forward else 1
        for pixels in (forward_groups if forward else backward_groups):
            px, py = xs[pixels].long(), ys[pixels].long()
            # A neighbour beyond the border stands in as the pixel itself (a no-op candidate).
            horizontal = torch.where((px + step >= 0) & (px + step < w), pixels + step, pixels)
            vertical = torch.where((py + step >= 0) & (py + step < h), pixels + step * w, pixels)
            neighbours = torch.stack([horizontal, vertical])
            cand_x, cand_y = dx[:, 0, neighbours], dy[:, 0, neighbours]  # (B, 2, n)
            state = _improve(matcher, pixels, dx[:, :, pixels], dy[:, :, pixels], score[:, :, pixels],
                             cand_x, cand_y)
            if radii:
                cand_x, cand_y = _search(state[0], state[1], radii, generator)
                state = _improve(matcher, pixels, *state, cand_x, cand_y)
            dx[:, :, pixels], dy[:, :, pixels], score[:, :, pixels] = state
        if callback is not None:
            callback(iteration, _result(matcher, dx, dy, score, h, w))
    return _result(matcher, dx, dy, score, h, w)


def _schedule(height: int, width: int, schedule: str, device: torch.device) -> list[torch.Tensor]:
    """Groups of flat pixel indices that are updated together, in forward scan order."""
    index = torch.arange(height * width, device=device)
    if schedule == "jacobi":
        return [index]
    diagonal = (index // width) + (index % width)
    return [index[diagonal == d] for d in range(height + width - 1)]


def _search(dx: torch.Tensor, dy: torch.Tensor, radii: list[int], generator: torch.Generator | None
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Random-search candidates (B, R, n) around the (B, 1, n) current offsets."""
    b, _, n = dx.shape
    r = torch.tensor(radii, dtype=dx.dtype, device=dx.device).view(1, -1, 1)
    shape = (b, len(radii), n)
    jx = torch.round((2 * torch.rand(shape, generator=generator, device=dx.device) - 1) * r)
    jy = torch.round((2 * torch.rand(shape, generator=generator, device=dx.device) - 1) * r)
    return dx + jx, dy + jy


def _improve(matcher: _Matcher, pixels: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor,
             score: torch.Tensor, cand_x: torch.Tensor, cand_y: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keep, per pixel, the best of its (B, 1, n) offset and the (B, M, n) candidates."""
    cand_x, cand_y = matcher.clamp(cand_x, cand_y, pixels)
    cand_score = matcher.scores(cand_x, cand_y, pixels)
    all_x = torch.cat([dx, cand_x], dim=1).unsqueeze(-1)
    all_y = torch.cat([dy, cand_y], dim=1).unsqueeze(-1)
    all_score = torch.cat([score, cand_score], dim=1).unsqueeze(-1)
    # The current offset comes first, so ties keep it (only strict improvements are taken).
    best = grouped_hard_argmax(all_score, all_score.shape[1], all_x, all_y, all_score)
    return tuple(v.squeeze(-1) for v in best)  # type: ignore[return-value]


def _result(matcher: _Matcher, dx: torch.Tensor, dy: torch.Tensor, score: torch.Tensor,
            height: int, width: int) -> NNFResult:
    b = dx.shape[0]
    fdx, fdy = dx.view(b, 1, height, width), dy.view(b, 1, height, width)
    # The score is <a, b> - |b|^2 / 2; adding |a|^2 / 2 back and doubling gives -SSD (the
    # features of A end in a constant 1, which is not part of the patch).
    norm_a = (torch.sum(matcher.features_a ** 2, dim=2) - 1).view(b, 1, height, width)
    channels = matcher.reconstruct(fdx, fdy)
    return NNFResult(offsets=torch.cat([fdx, fdy], dim=1),
                     reconstruction=torch.cat(channels, dim=1),
                     score=2 * score.view(b, 1, height, width) - norm_a)
