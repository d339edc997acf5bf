"""Differentiable PatchMatch (paper section 3.2), as reusable layers.

The generalised PatchMatch of Barnes et al. is unrolled as a recurrent network:

1. *Particle sampling*: the search range of every pixel is split into ``k`` equal intervals and
   one particle is drawn uniformly inside each, which keeps the particles diverse.
2. *Propagation*: every pixel receives its neighbours' particles along one image axis, a
   convolution with one-hot filters, so each interval now holds ``filter_size`` candidates.
3. *Evaluation*: candidates are scored by a feature inner product and, inside each interval,
   replaced by their softmax-weighted mean (a differentiable arg-max).

Particles are kept as offsets normalised to ``[0, 1)`` inside their interval, so propagation
moves relative positions between pixels whose search ranges differ.  The generic layers
(:func:`propagate`, :func:`grouped_soft_argmax`) work on any (B, K, H, W) field and are shared
with the 2-D nearest-neighbour-field search in :mod:`deeppruner.nnf`.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
import torch.nn.functional as F

from .warping import CorrelationVolume, correlation

__all__ = [
    "make_patch_match_noise",
    "one_hot_filters",
    "propagate",
    "grouped_soft_argmax",
    "interval_particles",
    "patch_match_1d",
]


def one_hot_filters(filter_size: int, axis: str, device: torch.device | None = None) -> torch.Tensor:
    """The propagation filters of the paper's Fig. 3: ``filter_size`` one-hot 1-D kernels.

    Shape (filter_size, 1, 1, fh, fw) for ``F.conv3d`` over a (B, 1, K, H, W) field, with
    ``(fh, fw) = (filter_size, 1)`` for ``axis="vertical"`` and ``(1, filter_size)`` otherwise.
    Filter ``t`` copies the neighbour at offset ``t - filter_size // 2``.
    """
    eye = torch.eye(filter_size, device=device)
    if axis == "vertical":
        return eye.view(filter_size, 1, 1, filter_size, 1)
    if axis == "horizontal":
        return eye.view(filter_size, 1, 1, 1, filter_size)
    raise ValueError(f"axis must be 'horizontal' or 'vertical', got {axis!r}")


def propagate(field: torch.Tensor, filter_size: int, axis: str) -> torch.Tensor:
    """Propagation layer: gather each pixel's neighbours along ``axis`` (zero beyond the border).

    ``field`` is (B, K, H, W); the result is (B, K * filter_size, H, W) with the candidates of
    particle ``k`` at channels ``k * filter_size + t``, ``t`` indexing the neighbour offset
    ``t - filter_size // 2``.  Equal to the convolution with :func:`one_hot_filters`, computed
    as shifted copies (exact, and cheaper than a convolution).
    """
    if axis not in ("horizontal", "vertical"):
        raise ValueError(f"axis must be 'horizontal' or 'vertical', got {axis!r}")
    r = filter_size // 2
    b, k, h, w = field.shape
    if axis == "vertical":
        padded = F.pad(field, (0, 0, r, r))
        shifted = [padded[:, :, t:t + h, :] for t in range(filter_size)]
    else:
        padded = F.pad(field, (r, r, 0, 0))
        shifted = [padded[:, :, :, t:t + w] for t in range(filter_size)]
    return torch.stack(shifted, dim=2).reshape(b, k * filter_size, h, w)


def grouped_soft_argmax(scores: torch.Tensor, group: int, *values: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Evaluation layer's soft arg-max inside consecutive groups of ``group`` channels.

    ``scores`` and each of ``values`` are (B, K * group, H, W); returns, for each value tensor,
    the (B, K, H, W) softmax(scores)-weighted mean over every group.
    """
    b, n, h, w = scores.shape
    weights = torch.softmax(scores.view(b, n // group, group, h, w), dim=2)
    return tuple(torch.sum(v.view(b, n // group, group, h, w) * weights, dim=2) for v in values)


def interval_particles(min_disparity: torch.Tensor, max_disparity: torch.Tensor, count: int,
                       noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Particle sampling layer: one uniform particle per interval of ``[min, max]``.

    ``min_disparity`` and ``max_disparity`` are (B, 1, H, W).  Returns ``(offsets, starts)``,
    both (B, count, H, W): the particle offsets normalised to ``[0, 1)`` inside their interval
    (``noise`` if given, else freshly drawn) and the interval start disparities.
    """
    b, _, h, w = min_disparity.shape
    # arange with a float step, as the released models did, so interval starts match bit for bit.
    fractions = torch.arange(0.0, 1.0, 1.0 / count, device=min_disparity.device)[:count].view(count, 1, 1)
    starts = min_disparity + (max_disparity - min_disparity) * fractions
    if noise is None:
        noise = min_disparity.new_empty(b, count, h, w).uniform_(0, 1)
    elif noise.shape != (b, count, h, w):
        raise ValueError(f"patch_match noise must have shape {(b, count, h, w)}, got {tuple(noise.shape)}")
    return noise.to(min_disparity.dtype), starts


def patch_match_1d(left: torch.Tensor, right: torch.Tensor, min_disparity: torch.Tensor,
                   max_disparity: torch.Tensor, sample_count: int, iteration_count: int,
                   filter_size: int = 3, temperature: float = 7.0,
                   axes: Sequence[str] = ("horizontal", "vertical"),
                   noise: torch.Tensor | None = None, *, reference: bool = False,
                   scorer: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """Differentiable PatchMatch over disparities along image rows.

    Args:
        left, right: (B, C, H, W) matching features.
        min_disparity, max_disparity: (B, 1, H, W) search range in pixels of this level; it is
            widened to whole pixels (floor / ceil) first.
        sample_count: number of intervals, i.e. particles kept per pixel.
        iteration_count: unrolled iterations; each runs propagation + evaluation once per axis.
        filter_size: propagation neighbourhood (odd).
        temperature: multiplies the matching scores before the softmax.
        axes: propagation axis of each step inside an iteration.
        noise: optional (B, sample_count, H, W) offsets in [0, 1) for the particle sampling.
        reference: evaluate candidates with the plain gather implementation of
            :func:`~deeppruner.network.warping.correlation` (slow, kept for checks and timings).
        scorer: maps (B, N, H, W) disparities to their left-right correlation; by default a
            :class:`~deeppruner.network.warping.CorrelationVolume` over the search range, built once
            per call.  Callers evaluating several searches on one feature pair pass one shared
            volume here.

    Returns:
        (B, sample_count, H, W) disparity particles, one per interval.
    """
    if iteration_count < 1:
        raise ValueError(f"iteration_count must be at least 1, got {iteration_count}")
    min_disparity = torch.floor(min_disparity)
    max_disparity = torch.ceil(max_disparity)
    offsets, starts = interval_particles(min_disparity, max_disparity, sample_count, noise)
    if reference:
        def scorer(d: torch.Tensor) -> torch.Tensor:
            return correlation(left, right, d, reference=True)
    elif scorer is None:
        scorer = CorrelationVolume(left, right, max(0, int(torch.ceil(max_disparity.max()).item())))
    starts = starts.repeat_interleave(filter_size, dim=1)
    disparity = starts
    for _ in range(iteration_count):
        for axis in axes:
            candidates = propagate(offsets, filter_size, axis)
            # Same association as the released code: (offset * range) / count + start.
            disparity = candidates * (max_disparity - min_disparity) * (1.0 / sample_count) + starts
            scores = scorer(disparity) * temperature
            offsets, disparity = grouped_soft_argmax(scores, filter_size, candidates, disparity)
    return disparity


def make_patch_match_noise(config: Any, height: int, width: int, seed: int = 0,
                           batch: int = 1) -> list["Any"]:
    """Seeded PatchMatch particle offsets for a padded ``height`` x ``width`` network input.

    One (B, K, H/s, W/s) float32 tensor in [0, 1) per PatchMatch call: K =
    ``patch_match.sample_count`` (12) for the first, and for the ``patch_match`` post-CRP
    sampler (the ``*-sceneflow`` presets) a second with K = ``post_crp_sample_count`` (7).
    A config without ``patch_match`` (PSMNet) gets none: ``[]``.
    """
    if getattr(config, "patch_match", None) is None:  # PSMNet: no PatchMatch, no noise
        return []
    gen = torch.Generator().manual_seed(seed)
    s = config.scale
    counts = [config.patch_match.sample_count]
    if getattr(config, "use_crp", True) and config.post_crp_sampler == "patch_match":
        counts.append(config.post_crp_sample_count)
    return [torch.rand(batch, k, height // s, width // s, generator=gen) for k in counts]
