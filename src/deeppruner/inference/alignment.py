"""Vertical misalignment of a "rectified" pair: measured from its disparity map, and corrected.

Every stereo network, ours included, assumes that a point lies on the same row in both views.
A rig whose calibration has drifted, or a pair rectified with a slightly wrong model, breaks
that: on the synthetic validation pairs a right view one row off raises the default's bad-2 by
about 8 points, two rows by about 18 (``benchmarks/NOTES_train.md``), and nothing in the map
says so.  :func:`estimate_vertical_misalignment` measures what is left after a prediction: it
samples the right image at ``x - d`` and fits the vertical offset ``dy(x, y) = offset + slope_x
* u + slope_y * v`` (``u``, ``v`` the pixel's position over the image's width and height, from
-0.5 to 0.5) that best explains the remaining differences, by robust Gauss-Newton on locally
normalised grey values, so that a gain, an offset or vignetting between the views does not read
as a shift.  :class:`AlignedPredictor` (``--vertical-align auto``, the default) resamples the
right image's rows by the estimate and predicts again when the misalignment reaches
:attr:`AlignConfig.threshold` anywhere in the image.

Layout: images H x W x 3 uint8, disparities H x W float32 in pixels (the
:class:`~deeppruner.inference.predictor.Predictor` API); ``dy`` in pixels, positive where the
right view's content lies lower than the left's.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..classical.sgm import luma
from .notes import PredictionNote
from .predictor import Predictor, WrappingPredictor

__all__ = ["ALIGN_MODES", "AlignConfig", "AlignedPredictor", "MisalignmentWarning", "VerticalMisalignment",
           "check_align", "estimate_vertical_misalignment", "offset_field", "resample_rows",
           "with_alignment"]

ALIGN_MODES = ("auto", "off")
"""Values of ``--vertical-align``: ``auto`` measures and corrects (:class:`AlignedPredictor`), ``off`` never looks."""


class MisalignmentWarning(PredictionNote):
    """Issued by :class:`AlignedPredictor` for a pair whose views were (or stay) vertically misaligned."""


@dataclass(frozen=True)
class AlignConfig:
    """How :class:`AlignedPredictor` decides and corrects.

    * ``threshold``: px; a pair is resampled when the estimated ``|dy|`` reaches this at a corner
      of the image and is at least ``min_sigmas`` standard errors from 0.
    * ``max_passes``: extra predictions at most.  The estimate from a misaligned pair's map
      falls short of the true offset (the network partly explains the shift along slanted
      edges), so a second pass measures and removes what the first left.
    * ``window``: side (px) of the local mean and contrast that normalise the grey values.
    * ``iterations``: Gauss-Newton steps of each estimate.
    * ``model``: ``"affine"`` fits the offset and both slopes (a shift, a rotation about the
      optical axis, a vertical scale); ``"offset"`` the offset alone.
    * ``max_misfit``: a pair whose map explains it this badly (:attr:`VerticalMisalignment.misfit`;
      about 1.4 for a map unrelated to the images, 0.35-0.8 for the default's maps of synthetic
      pairs) is left alone: its estimate means nothing.
    * ``min_gain``: a corrected prediction replaces the first only if its misfit is lower by
      this fraction, so a correction that does not make the views match better changes nothing.
    """

    threshold: float = 0.5
    max_passes: int = 2
    min_sigmas: float = 4.0
    window: int = 9
    iterations: int = 6
    model: str = "affine"
    max_misfit: float = 1.1
    min_gain: float = 0.03

    def __post_init__(self) -> None:
        if not (self.threshold > 0 and self.max_passes >= 0 and self.min_sigmas >= 0
                and self.window >= 3 and self.window % 2 == 1 and self.iterations >= 1
                and self.model in ("affine", "offset")):
            raise ValueError(f"AlignConfig: invalid settings {self}")


@dataclass(frozen=True)
class VerticalMisalignment:
    """An estimated vertical offset field ``dy = offset + slope_x * u + slope_y * v`` (px).

    ``u = (x - (W - 1) / 2) / W`` and ``v = (y - (H - 1) / 2) / H``, in the right image's
    coordinates (where :func:`resample_rows` applies it), so ``slope_x`` is the change
    of ``dy`` from the left edge to the right one (a rotation about the optical axis) and
    ``slope_y`` from top to bottom (a vertical scale).  ``corner_sigma`` is the standard error of
    the largest corner value ``max_abs``; ``pixels`` the number of pixels that entered the fit.
    """

    offset: float
    slope_x: float
    slope_y: float
    max_abs: float
    corner_sigma: float
    pixels: int
    misfit: float = float("nan")
    """Robust spread (1.4826 x the median absolute deviation) of the locally normalised grey
    differences between the left image and the right one sampled at ``x - d``, before any
    vertical offset: how well the map explains the pair as given (small for a good map of a
    rectified pair, about 1.4 for a map unrelated to the images)."""

    @property
    def params(self) -> np.ndarray:
        """(offset, slope_x, slope_y) as a float64 array."""
        return np.array([self.offset, self.slope_x, self.slope_y], dtype=np.float64)

    def field(self, height: int, width: int) -> np.ndarray:
        """``dy`` at every pixel of a ``height`` x ``width`` image, float32 (:func:`offset_field`)."""
        return offset_field(self.params, height, width)

    def significant(self, config: AlignConfig) -> bool:
        """Whether this misalignment is large and certain enough for ``config`` to correct it,
        measured on a map that explains the pair (``misfit`` at most ``config.max_misfit``)."""
        return (self.max_abs >= config.threshold and self.max_abs >= config.min_sigmas * self.corner_sigma
                and self.misfit <= config.max_misfit)

    def describe(self) -> str:
        """A short human reading, e.g. ``"1.2 px (offset +1.10 px, +0.20 px left to right, -0.10 px
        top to bottom)"``."""
        return (f"{self.max_abs:.1f} px (offset {self.offset:+.2f} px, {self.slope_x:+.2f} px left to right, "
                f"{self.slope_y:+.2f} px top to bottom)")


def _coordinates(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    y = (torch.arange(height, dtype=torch.float32) - (height - 1) / 2) / height
    x = (torch.arange(width, dtype=torch.float32) - (width - 1) / 2) / width
    return x.view(1, width).expand(height, width), y.view(height, 1).expand(height, width)


def offset_field(params: np.ndarray, height: int, width: int) -> np.ndarray:
    """``dy = offset + slope_x * u + slope_y * v`` (``params`` = (offset, slope_x, slope_y), px;
    ``u``, ``v`` as in :class:`VerticalMisalignment`) at every pixel of a ``height`` x ``width``
    image, float32: what :func:`resample_rows` takes."""
    u, v = _coordinates(height, width)
    offset, slope_x, slope_y = (float(p) for p in params)
    return (offset + slope_x * u + slope_y * v).numpy().astype(np.float32)


def _normalised(grey: torch.Tensor, window: int) -> torch.Tensor:
    """Grey values minus their local mean over their local contrast: blind to gain, offset and
    vignetting, which vary slowly.  The variance floor (2 grey levels squared) keeps flat,
    noisy regions near 0."""
    pad = [window // 2] * 4
    mean = F.avg_pool2d(F.pad(grey, pad, mode="replicate"), window, 1)
    square = F.avg_pool2d(F.pad(grey * grey, pad, mode="replicate"), window, 1)
    return (grey - mean) / torch.sqrt((square - mean * mean).clamp_min(0.0) + 4.0)


def _sample(image: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``image`` (1, C, H, W) sampled at (``x``, ``y``) ((H, W) px each; bilinear, border
    replicated), (C, H, W)."""
    h, w = image.shape[-2:]
    grid = torch.stack([2.0 * x / max(w - 1, 1) - 1.0, 2.0 * y / max(h - 1, 1) - 1.0], -1)[None]
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=True)[0]


MIN_PIXELS = 1000
"""Fewer usable pixels than this and :func:`estimate_vertical_misalignment` gives no estimate."""


def estimate_vertical_misalignment(left_rgb: np.ndarray, right_rgb: np.ndarray, disparity: np.ndarray,
                                   config: AlignConfig = AlignConfig()) -> VerticalMisalignment | None:
    """The vertical offset field that best aligns ``right_rgb`` sampled at ``x - disparity`` with ``left_rgb``.

    Robust (Huber-weighted) Gauss-Newton over every pixel whose match lies inside the right
    image; pixels the map gets wrong (occlusions, errors) carry large residuals and little weight.
    Returns None where the pair cannot tell (fewer than :data:`MIN_PIXELS` usable pixels, or no
    horizontal structure to measure a vertical offset on).
    """
    h, w = disparity.shape
    if left_rgb.shape[:2] != (h, w) or right_rgb.shape[:2] != (h, w):
        raise ValueError("estimate_vertical_misalignment: images and disparity differ in size")
    left = _normalised(luma(left_rgb)[None, None], config.window)[0, 0]
    right = _normalised(luma(right_rgb)[None, None], config.window)
    right_dy = torch.zeros_like(right)
    right_dy[..., 1:-1, :] = (right[..., 2:, :] - right[..., :-2, :]) / 2.0
    d = torch.from_numpy(np.ascontiguousarray(disparity, dtype=np.float32))
    rows = torch.arange(h, dtype=torch.float32).view(h, 1).expand(h, w)
    xs = torch.arange(w, dtype=torch.float32).view(1, w) - d
    inside = torch.isfinite(d) & (xs >= 0) & (xs <= w - 1)
    xs = torch.where(inside, xs, torch.zeros_like(xs))
    # The field lives in the right image's coordinates (it is what resample_rows applies there),
    # so each pixel's slope term is taken at its match's column, not at its own.
    _, v = _coordinates(h, w)
    u = (xs - (w - 1) / 2) / w
    basis = torch.stack([torch.ones_like(u), u, v])[: 3 if config.model == "affine" else 1]
    k = basis.shape[0]
    params = torch.zeros(k, dtype=torch.float64)
    normal = torch.eye(k, dtype=torch.float64)
    scale, used, misfit = 1.0, 0, float("nan")
    for step in range(config.iterations):
        ys = rows + (basis * params.float().view(k, 1, 1)).sum(0)
        ok = inside & (ys >= 1) & (ys <= h - 2)
        used = int(ok.sum())
        if used < MIN_PIXELS:
            return None
        residual = left - _sample(right, xs, ys)[0]
        gradient = _sample(right_dy, xs, ys)[0]
        values = residual[ok]
        scale = float(1.4826 * (values - values.median()).abs().median()) + 1e-6
        if step == 0:
            misfit = scale
        weight = torch.where(ok, 1.0 / (residual.abs() / (1.5 * scale)).clamp_min(1.0), torch.zeros_like(residual))
        jacobian = (gradient * basis).flatten(1).double()  # d(sampled right)/d(params)
        weighted = jacobian * weight.flatten().double()
        normal = weighted @ jacobian.T
        if float(torch.linalg.eigvalsh(normal)[0]) <= 1e-6 * max(float(normal.trace()), 1e-12):
            return None
        params = params + torch.linalg.solve(normal, weighted @ residual.flatten().double())
    corners = torch.tensor([[1.0, su * 0.5, sv * 0.5] for su in (-1, 1) for sv in (-1, 1)], dtype=torch.float64)[:, :k]
    values = corners @ params
    worst = int(values.abs().argmax())
    covariance = torch.linalg.inv(normal) * scale ** 2
    sigma = float(torch.sqrt(corners[worst] @ covariance @ corners[worst]))
    offset, slope_x, slope_y = (float(p) for p in torch.cat([params, torch.zeros(3 - k, dtype=torch.float64)]))
    return VerticalMisalignment(offset, slope_x, slope_y, float(values.abs().max()), sigma, used, misfit)


def resample_rows(right_rgb: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """``right_rgb`` (H x W x 3 uint8) sampled at rows ``y + dy`` (bilinear, border replicated), uint8."""
    h, w = right_rgb.shape[:2]
    image = torch.from_numpy(np.ascontiguousarray(right_rgb, dtype=np.float32)).permute(2, 0, 1)[None]
    xs = torch.arange(w, dtype=torch.float32).view(1, w).expand(h, w)
    ys = torch.arange(h, dtype=torch.float32).view(h, 1) + torch.from_numpy(np.asarray(dy, dtype=np.float32))
    return _sample(image, xs, ys).permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


class AlignedPredictor(WrappingPredictor):
    """``base`` that checks each prediction for vertical misalignment and corrects it.

    After ``base.predict``, :func:`estimate_vertical_misalignment` measures the pair; when the
    misalignment is :meth:`~VerticalMisalignment.significant`, the right image's rows are
    resampled by the estimate and the pair predicted again, up to ``config.max_passes`` times
    (each pass's residual added to the correction), and the prediction that explains its pair
    best (lowest :attr:`~VerticalMisalignment.misfit`) is returned: the first one unless a
    corrected one is better by ``config.min_gain``.  A :class:`MisalignmentWarning` says what was found and done.  A
    well-rectified pair costs one estimate (no second prediction).  :meth:`predict_candidates`
    is the base's, uncorrected.  The wrapped predictor is :attr:`inner`
    (:class:`~deeppruner.inference.predictor.WrappingPredictor`).
    """

    def __init__(self, base: Predictor, config: AlignConfig = AlignConfig()) -> None:
        super().__init__(base)
        self.align_config = config

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The base's (disparity, uncertainty), from a row-corrected right image where needed."""
        cfg = self.align_config
        disparity, uncertainty = self.inner.predict(left_rgb, right_rgb, seed=seed)
        found = estimate_vertical_misalignment(left_rgb, right_rgb, disparity, cfg)
        if found is None or not found.significant(cfg):
            return disparity, uncertainty
        h, w = disparity.shape
        best = None
        correction = found.params
        for _ in range(cfg.max_passes):
            shifted = resample_rows(right_rgb, offset_field(correction, h, w))
            d, unc = self.inner.predict(left_rgb, shifted, seed=seed)
            residual = estimate_vertical_misalignment(left_rgb, shifted, d, cfg)
            if residual is None:
                break
            if residual.misfit <= (1.0 - cfg.min_gain) * (best[2] if best else found).misfit:
                best = (d, unc, residual, correction)
            if not residual.significant(cfg):
                break
            correction = correction + residual.params
        if best is None:
            warnings.warn(MisalignmentWarning(
                f"the views look vertically misaligned by {found.describe()}, but resampling the right "
                "image's rows did not make them match better; kept the prediction of the pair as given "
                "(check the rectification)"), stacklevel=2)
            return disparity, uncertainty
        left_over = f"; {best[2].max_abs:.1f} px remain: rectify the pair" if best[2].max_abs >= cfg.threshold else ""
        warnings.warn(MisalignmentWarning(
            f"the views were vertically misaligned by {found.describe()}; predicted again with the right "
            f"image's rows resampled by {best[3][0]:+.2f} px at the centre{left_over} "
            "(--vertical-align off keeps the pair as given)"), stacklevel=2)
        return best[0], best[1]


def check_align(mode: str) -> None:
    """Refuse an unknown ``--vertical-align`` with a one-line :class:`~deeppruner.DeepPrunerInputError`."""
    from ..errors import DeepPrunerInputError

    if mode not in ALIGN_MODES:
        raise DeepPrunerInputError(f"--vertical-align: unknown mode {mode!r}; choose one of {', '.join(ALIGN_MODES)}")


def with_alignment(predictor: Predictor, mode: str) -> Predictor:
    """``predictor`` as ``--vertical-align mode`` asks: in an :class:`AlignedPredictor` for ``auto``,
    unchanged for ``off``."""
    check_align(mode)
    return AlignedPredictor(predictor) if mode == "auto" else predictor
