"""Differentiable PatchMatch for dense nearest-neighbour fields between any two images.

The stereo search of :mod:`deeppruner.network.patchmatch` looks along image rows only; here the same
layers search a 2-D offset field ``(dx, dy)`` so that ``A(x, y) ~ B(x + dx, y + dy)``:

1. *Particle sampling*: every pixel draws ``samples`` particles over the whole of image B,
   stratified as a Latin hypercube: the valid ``dx`` range and the valid ``dy`` range are each
   split into ``samples`` intervals (:func:`~deeppruner.network.patchmatch.interval_particles`) and a
   per-pixel random permutation pairs them, so every column band and every row band of B holds
   exactly one particle.
2. *Propagation*: :func:`~deeppruner.network.patchmatch.propagate` applied to both offset components,
   horizontally then vertically; particle ``k`` of a pixel competes with particle ``k`` of its
   neighbours, so the ``samples`` particles stay independent chains, as in the stereo search.
3. *Evaluation*: candidates are scored by comparing A's features with B's features at the
   candidate position (integer look-up, offsets rounded) with ``score``: ``"ssd"`` (minus half
   the squared distance, the default, right for raw patches), ``"dot"`` (inner product) or
   ``"cosine"``; ``mode="soft"`` keeps the
   softmax(temperature * score)-weighted mean of each group (differentiable), ``mode="hard"``
   the arg-max.
4. *Random search* (Barnes et al. 2009): around the best particle ``v0`` of each pixel, one
   candidate ``v0 + r_i * U[-1, 1]^2`` per radius ``r_i = window / 2^i`` down to one pixel is
   added to every chain, and each chain keeps (softly) the best of its own particle and those.

The output field and reconstruction are the soft (or hard) arg-max over the particle chains.
Look-ups at offsets pointing outside B are clamped onto B; propagation brings in the zero offset
from beyond the image border (the shared layer pads with zeros), a harmless extra candidate.

:mod:`deeppruner.nnf.classic` holds the non-differentiable reference and reuses the look-up and
scoring helpers below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F

from ..network.patchmatch import grouped_soft_argmax, interval_particles, propagate

__all__ = [
    "NNFResult",
    "SCORES",
    "DEFAULT_TEMPERATURES",
    "DEFAULT_FILTER_SIZE",
    "patch_features",
    "ssd_feature_pair",
    "dot_ssd_feature_pair",
    "grouped_hard_argmax",
    "sample_offsets_2d",
    "search_radii",
    "patch_match_2d",
    "psnr",
]


#: How features are compared (``score=`` of :func:`patch_match_2d`); higher is better.
#: ``"ssd"``: ``-|a - b|^2 / 2``; ``"dot"``: ``<a, b>``; ``"cosine"``: ``<a, b> / (|a| |b|)``.
SCORES: tuple[str, ...] = ("ssd", "dot", "cosine")

#: Default softmax temperature of each score: the best measured on photographs in [0, 1] with
#: 5x5 patch features (``benchmarks/NOTES_nnf.md``, "Library defaults").
DEFAULT_TEMPERATURES: dict[str, float] = {"ssd": 3000.0, "dot": 100.0, "cosine": 10000.0}

#: Default propagation filter size (taps per axis), the best measured (same notes).
DEFAULT_FILTER_SIZE = 7

COSINE_EPS = 1e-6


@dataclass
class NNFResult:
    """A nearest-neighbour field from A to B.

    Attributes:
        offsets: (B, 2, H, W) ``(dx, dy)`` in pixels, ``A(x, y) ~ B(x + dx, y + dy)``.
        reconstruction: (B, C, H, W) A rebuilt from B's pixels (or features) at the offsets.
        score: (B, 1, H, W) matching score of the kept match (higher is better).
    """

    offsets: torch.Tensor
    reconstruction: torch.Tensor
    score: torch.Tensor


def patch_features(image: torch.Tensor, k: int = 3, normalize: bool = True,
                   eps: float = 1e-6) -> torch.Tensor:
    """Plain-pixel features: every pixel's ``k x k`` neighbourhood stacked as channels.

    ``image`` is (B, C, H, W); the result is (B, C * k * k, H, W), the image replicated beyond
    its border.  With ``normalize`` each patch vector is made zero-mean and unit-norm, so the
    inner product of two of them is their normalised cross-correlation in ``[-1, 1]``.
    """
    if k < 1 or k % 2 == 0:
        raise ValueError(f"patch size must be a positive odd number, got {k}")
    b, c, h, w = image.shape
    r = k // 2
    padded = F.pad(image, (r, r, r, r), mode="replicate") if r else image
    features = F.unfold(padded, k).view(b, c * k * k, h, w)
    if normalize:
        features = features - features.mean(dim=1, keepdim=True)
        features = features / (features.norm(dim=1, keepdim=True) + eps)
    return features


def ssd_feature_pair(image_a: torch.Tensor, image_b: torch.Tensor, k: int = 5
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw ``k x k`` patch features of A and B, to be matched with ``score="ssd"`` (the default).

    Returns two (B, C * k * k, H, W) tensors: :func:`patch_features` without normalisation, so
    :func:`patch_match_2d` ranks candidates by the sum of squared differences of the patches.
    """
    return patch_features(image_a, k, normalize=False), patch_features(image_b, k, normalize=False)


def dot_ssd_feature_pair(image_a: torch.Tensor, image_b: torch.Tensor, k: int = 5
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Patch features of A and B whose plain inner product (``score="dot"``) ranks by patch SSD.

    Returns (B, C * k * k + 1, H, W) features ``[a, 1]`` for A and ``[b, -|b|^2 / 2]`` for B:
    ``<[a, 1], [b, -|b|^2 / 2]> = -SSD(a, b) / 2 + |a|^2 / 2`` and ``|a|^2`` is the same for every
    candidate of a pixel (the classic PatchMatch scores this way).
    """
    a, b = ssd_feature_pair(image_a, image_b, k)
    return (torch.cat([a, torch.ones_like(a[:, :1])], dim=1),
            torch.cat([b, -0.5 * torch.sum(b * b, dim=1, keepdim=True)], dim=1))


def grouped_hard_argmax(scores: torch.Tensor, group: int, *values: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Hard counterpart of :func:`~deeppruner.network.patchmatch.grouped_soft_argmax`.

    ``scores`` and each of ``values`` are (B, K * group, H, W); returns, for each value tensor,
    the (B, K, H, W) value at the highest-scoring channel of every group (first one on ties).
    """
    b, n, h, w = scores.shape
    best = scores.view(b, n // group, group, h, w).argmax(dim=2, keepdim=True)
    return tuple(v.view(b, n // group, group, h, w).gather(2, best).squeeze(2) for v in values)


def search_radii(window: float) -> list[int]:
    """Random-search radii ``window, window / 2, window / 4, ...`` down to one pixel."""
    radii = []
    r = float(window)
    while r >= 1.0:
        radii.append(int(r))
        r /= 2.0
    return radii


def sample_offsets_2d(batch: int, height: int, width: int, height_b: int, width_b: int,
                      samples: int, generator: torch.Generator | None = None,
                      device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Particle sampling for a 2-D offset field: Latin-hypercube particles over all of B.

    Returns ``(dx, dy)``, each (batch, samples, height, width) integer-valued floats, such that
    every particle of pixel ``(x, y)`` points inside the ``height_b x width_b`` image B.
    """
    x, y = _grid(height, width, device)
    x = x.view(1, 1, height, width).expand(batch, 1, height, width)
    y = y.view(1, 1, height, width).expand(batch, 1, height, width)
    shape = (batch, samples, height, width)
    noise_x = torch.rand(shape, generator=generator, device=device)
    noise_y = torch.rand(shape, generator=generator, device=device)
    # Half-open ranges [-x, width_b - x): flooring a particle then lands on a valid pixel.
    fx, start_x = interval_particles(-x, width_b - x, samples, noise_x)
    fy, start_y = interval_particles(-y, height_b - y, samples, noise_y)
    # Pair the dx intervals with a random permutation of the dy intervals (per pixel).
    order = torch.rand(shape, generator=generator, device=device).argsort(dim=1)
    fy, start_y = fy.gather(1, order), start_y.gather(1, order)
    dx = torch.floor(start_x + fx * (width_b / samples))
    dy = torch.floor(start_y + fy * (height_b / samples))
    return torch.minimum(dx, width_b - 1 - x), torch.minimum(dy, height_b - 1 - y)


def psnr(reconstruction: torch.Tensor, target: torch.Tensor, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB between two tensors of the same shape."""
    mse = torch.mean((reconstruction.detach().float() - target.detach().float()) ** 2).item()
    return float("inf") if mse == 0 else 10.0 * torch.log10(torch.tensor(peak * peak / mse)).item()


def patch_match_2d(features_a: torch.Tensor, features_b: torch.Tensor, iterations: int = 5,
                   samples: int = 4, window: float | None = None, temperature: float | None = None,
                   mode: str = "soft", image_b: torch.Tensor | None = None,
                   filter_size: int = DEFAULT_FILTER_SIZE, generator: torch.Generator | None = None,
                   callback: Callable[[int, NNFResult], None] | None = None,
                   score: str = "ssd") -> NNFResult:
    """Differentiable PatchMatch: the nearest-neighbour field from A to B.

    Args:
        features_a: (B, C, H, W) features of image A (e.g. :func:`patch_features` or a network's).
        features_b: (B, C, Hb, Wb) features of image B; B may differ in size from A.
        iterations: unrolled iterations (propagation on both axes, then random search).
        samples: particles (independent chains) per pixel.
        window: first random-search radius in pixels; default ``max(Hb, Wb)``.
        temperature: multiplies the scores before the softmax (soft mode only); default
            :data:`DEFAULT_TEMPERATURES` of ``score`` (measured for patches of images in ``[0, 1]``;
            ``"ssd"`` scores are in squared intensity units, so other ranges need another value).
        mode: ``"soft"`` (softmax-weighted means, differentiable) or ``"hard"`` (arg-max).
        image_b: optional (B, C_img, Hb, Wb) image to rebuild A from; default ``features_b``.
        filter_size: propagation neighbourhood (odd taps per axis).
        generator: random generator for the particle sampling and the random search.
        callback: called as ``callback(iteration, result)`` after every iteration.
        score: how a candidate is scored (:data:`SCORES`): ``"ssd"`` (default) minus half the
            squared distance of the feature vectors, right for raw patches
            (:func:`ssd_feature_pair`, ``F.unfold``); ``"dot"`` their inner product, for learned
            or already normalised features (:func:`patch_features`, :func:`dot_ssd_feature_pair`);
            ``"cosine"`` the inner product of the unit-normalised vectors.

    Returns:
        The :class:`NNFResult` (its ``score`` in the chosen measure); in soft mode its offsets and reconstruction carry gradients to
        both feature maps (and to ``image_b``).
    """
    if mode not in ("soft", "hard"):
        raise ValueError(f"mode must be 'soft' or 'hard', got {mode!r}")
    if score not in SCORES:
        raise ValueError(f"score must be one of {', '.join(SCORES)}, got {score!r}")
    if filter_size < 1 or filter_size % 2 == 0:
        raise ValueError(f"filter_size must be a positive odd number, got {filter_size}")
    if temperature is None:
        temperature = DEFAULT_TEMPERATURES[score]
    if iterations < 0 or samples < 1:
        raise ValueError(f"need iterations >= 0 and samples >= 1, got {iterations} and {samples}")
    _check_pair(features_a, features_b, image_b)
    b, _, h, w = features_a.shape
    hb, wb = features_b.shape[-2:]
    matcher = _Matcher(features_a, features_b, image_b if image_b is not None else features_b, score)
    select = grouped_soft_argmax if mode == "soft" else grouped_hard_argmax
    scale = temperature if mode == "soft" else 1.0
    radii = search_radii(max(hb, wb) if window is None else window)

    def evaluate(dx: torch.Tensor, dy: torch.Tensor, group: int) -> tuple[torch.Tensor, ...]:
        dx, dy = matcher.clamp(dx, dy)
        scores = matcher.scores(dx, dy)
        return select(scores * scale, group, dx, dy, scores)

    dx, dy = sample_offsets_2d(b, h, w, hb, wb, samples, generator, features_a.device)
    dx, dy = dx.to(features_a.dtype), dy.to(features_a.dtype)
    score = matcher.scores(dx, dy)
    for iteration in range(1, iterations + 1):
        for axis in ("horizontal", "vertical"):
            dx, dy, score = evaluate(propagate(dx, filter_size, axis), propagate(dy, filter_size, axis),
                                     filter_size)
        if radii:
            dx, dy, score = evaluate(*_random_candidates(dx, dy, score, radii, generator), len(radii) + 1)
        if callback is not None:
            callback(iteration, matcher.reduce(dx, dy, score, select, scale))
    return matcher.reduce(dx, dy, score, select, scale)


def _random_candidates(dx: torch.Tensor, dy: torch.Tensor, score: torch.Tensor, radii: list[int],
                       generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Every chain's particle followed by one candidate per radius around the pixel's best."""
    b, k, h, w = dx.shape
    best = score.argmax(dim=1, keepdim=True)
    # The centre is a discrete choice: no gradient flows through where the search looks.
    cx = torch.round(dx.detach().gather(1, best)).unsqueeze(2)
    cy = torch.round(dy.detach().gather(1, best)).unsqueeze(2)
    r = torch.tensor(radii, dtype=dx.dtype, device=dx.device).view(1, 1, -1, 1, 1)
    shape = (b, k, len(radii), h, w)
    jx = torch.round((2 * torch.rand(shape, generator=generator, device=dx.device) - 1) * r)
    jy = torch.round((2 * torch.rand(shape, generator=generator, device=dx.device) - 1) * r)
    group = len(radii) + 1
    cand_x = torch.cat([dx.unsqueeze(2), cx + jx], dim=2).view(b, k * group, h, w)
    cand_y = torch.cat([dy.unsqueeze(2), cy + jy], dim=2).view(b, k * group, h, w)
    return cand_x, cand_y


def _grid(height: int, width: int, device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates ``(x, y)``, each (height, width) float."""
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float32, device=device),
                          torch.arange(width, dtype=torch.float32, device=device), indexing="ij")
    return x, y


def _check_pair(features_a: torch.Tensor, features_b: torch.Tensor, image_b: torch.Tensor | None) -> None:
    if features_a.dim() != 4 or features_b.dim() != 4:
        raise ValueError("features must be (B, C, H, W) tensors")
    if features_a.shape[:2] != features_b.shape[:2]:
        raise ValueError(f"features of A {tuple(features_a.shape)} and B {tuple(features_b.shape)} "
                         "need the same batch size and channels")
    if image_b is not None and (image_b.shape[0] != features_b.shape[0]
                                or image_b.shape[-2:] != features_b.shape[-2:]):
        raise ValueError(f"image_b {tuple(image_b.shape)} must match features_b {tuple(features_b.shape)} "
                         "in batch size, height and width")


class _Matcher:
    """Scores offsets between A's pixels and B, and rebuilds A from B.

    Fields are (B, N, H, W) over all of A's pixels, or (B, N, P) over a subset of ``P`` pixels
    whose flat indices ``pixels`` (P,) are given; the classic PatchMatch uses the latter.
    Features are kept channels-last, (B, pixels, C): a look-up then copies whole contiguous rows,
    several times faster on CPU than gathering every channel plane.
    """

    def __init__(self, features_a: torch.Tensor, features_b: torch.Tensor, image_b: torch.Tensor,
                 score: str = "dot") -> None:
        if score == "cosine":
            features_a = features_a / (features_a.norm(dim=1, keepdim=True) + COSINE_EPS)
            features_b = features_b / (features_b.norm(dim=1, keepdim=True) + COSINE_EPS)
        self.features_a = features_a.flatten(2).transpose(1, 2)
        self.flat_b = features_b.flatten(2).transpose(1, 2).contiguous()
        # "ssd": <a, b> - |a|^2 / 2 - |b|^2 / 2 = -|a - b|^2 / 2, from one inner product per candidate.
        self.half_norm_a = (0.5 * (self.features_a ** 2).sum(dim=2)) if score == "ssd" else None
        self.half_norm_b = (0.5 * (self.flat_b ** 2).sum(dim=2, keepdim=True)) if score == "ssd" else None
        self.image_b = image_b.flatten(2).transpose(1, 2).contiguous()
        self.size_a = tuple(features_a.shape[-2:])
        self.height_b, self.width_b = features_b.shape[-2:]
        x, y = _grid(*self.size_a, device=features_a.device)
        self.xs, self.ys = x.flatten(), y.flatten()

    def clamp(self, dx: torch.Tensor, dy: torch.Tensor, pixels: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Offsets moved onto B (look-ups beyond its border are clamped, not dropped)."""
        xs, ys = self._coords(dx, pixels)
        dx = torch.minimum(torch.maximum(dx, -xs), self.width_b - 1 - xs)
        dy = torch.minimum(torch.maximum(dy, -ys), self.height_b - 1 - ys)
        return dx, dy

    def scores(self, dx: torch.Tensor, dy: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        """(B, N, ...) scores of in-range offsets (B, N, ...) of all pixels or of ``pixels``."""
        index = self._index(dx, dy, pixels)
        a = self.features_a if pixels is None else self.features_a[:, pixels]
        # One candidate at a time: gathering all of them at once would hold C * N maps.
        out = [torch.einsum("bpc,bpc->bp", a, self._lookup(self.flat_b, index[:, n]))
               for n in range(index.shape[1])]
        if self.half_norm_b is not None and self.half_norm_a is not None:
            norm_a = self.half_norm_a if pixels is None else self.half_norm_a[:, pixels]
            out = [o - norm_a - self._lookup(self.half_norm_b, index[:, n])[..., 0]
                   for n, o in enumerate(out)]
        return torch.stack(out, dim=1).view(dx.shape)

    def reconstruct(self, dx: torch.Tensor, dy: torch.Tensor) -> list[torch.Tensor]:
        """Per channel of the image to rebuild, its (B, N, H, W) values at the offsets."""
        index = self._index(dx, dy)
        values = [self._lookup(self.image_b, index[:, n]) for n in range(index.shape[1])]
        stacked = torch.stack(values, dim=1)  # (B, N, P, C_img)
        return [stacked[..., c].view(dx.shape) for c in range(stacked.shape[-1])]

    def reduce(self, dx: torch.Tensor, dy: torch.Tensor, score: torch.Tensor,
               select: Callable[..., tuple[torch.Tensor, ...]], scale: float) -> NNFResult:
        """Collapse the (B, K, H, W) particle chains into one field and reconstruction."""
        k = dx.shape[1]
        fdx, fdy, fscore, *channels = select(score * scale, k, dx, dy, score, *self.reconstruct(dx, dy))
        return NNFResult(offsets=torch.cat([fdx, fdy], dim=1),
                         reconstruction=torch.cat(channels, dim=1), score=fscore)

    def _coords(self, field: torch.Tensor, pixels: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        if pixels is not None:
            return self.xs[pixels], self.ys[pixels]
        h, w = self.size_a
        return self.xs.view(h, w), self.ys.view(h, w)

    def _index(self, dx: torch.Tensor, dy: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        xs, ys = self._coords(dx, pixels)
        index = (ys + torch.round(dy)) * self.width_b + (xs + torch.round(dx))
        return index.detach().long().flatten(2) if pixels is None else index.detach().long()

    def _lookup(self, flat: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """(B, M, C) rows at (B, P) flat indices -> (B, P, C)."""
        if flat.shape[0] == 1:  # the common case; skips a copy through torch.stack
            return flat[0].index_select(0, index[0]).unsqueeze(0)
        return torch.stack([flat[i].index_select(0, index[i]) for i in range(flat.shape[0])])

