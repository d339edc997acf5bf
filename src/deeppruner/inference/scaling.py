"""``--scale``: predict a pair at a reduced size and bring the maps back to the input's.

The networks search at most ``max_disp`` (192) pixels.  A large photograph (a 12-megapixel
pair, Middlebury at full size) has nearer points beyond that and needs more memory and time
than a laptop has; halving both images halves every disparity and quarters the work.
:class:`ScaledPredictor` resizes both views by ``scale`` (an antialiased bilinear filter), runs
the wrapped predictor and upsamples its disparity and uncertainty bilinearly to the input size,
multiplied by the horizontal size ratio, so the outputs stay in input pixels (the layout of
:class:`~deeppruner.inference.predictor.Predictor`).

``--scale auto`` (:class:`AutoScaledPredictor`) chooses the scale per pair.  The embedded
networks were trained on 256x512 crops whose disparities stop at 128 px, so they match poorly
well before their 192 px search ends (``benchmarks/scale_large_disparity.py``).  A cheap
classical probe (:func:`probe_disparity_range`: the package's SGM on both images shrunk to
about 384 px wide) reads how far the pair's disparities reach, and :func:`choose_scale` takes
the largest scale of a fixed ladder that brings them within ``reach`` (144 px) at full size or
``shrunk_reach`` (192 px, the networks' search range) below it; a pair within ``reach`` runs at
its own size, unchanged.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from ..errors import DeepPrunerInputError
from .notes import PredictionNote
from .predictor import Predictor, WrappingPredictor

__all__ = ["AutoScaledPredictor", "DisparityRangeNote", "RangeEstimate", "RangeProbeConfig",
           "ScaledPredictor", "check_scale", "choose_scale", "colour_settings", "colour_top", "is_auto_scaled", "parse_scale", "probe_disparity_range",
           "resize_image", "upsample_map", "with_scale"]

Scale = float | str
"""A ``--scale``: a number in (0, 1] or ``"auto"``."""


def check_scale(scale: Scale) -> None:
    """Refuse a ``--scale`` that is neither ``"auto"`` nor in (0, 1] with a one-line
    :class:`~deeppruner.DeepPrunerInputError`."""
    if isinstance(scale, str):
        if scale != "auto":
            raise DeepPrunerInputError(f"--scale: must be 'auto' or a number above 0 and at most 1, got {scale!r}")
        return
    if not (0.0 < scale <= 1.0):
        raise DeepPrunerInputError(f"--scale: must be above 0 and at most 1, got {scale:g}")


def parse_scale(text: str) -> Scale:
    """A ``--scale`` argument as argparse's ``type``: ``"auto"``, the number it spells, or the
    text itself when it is neither, for :func:`check_scale` to refuse in one line (argparse's
    own error would add its usage)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        return text


def resize_image(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """An H x W x 3 uint8 image resized to ``height`` x ``width`` (antialiased bilinear)."""
    if rgb.shape[:2] == (height, width):
        return rgb
    return np.asarray(Image.fromarray(rgb).resize((width, height), Image.Resampling.BILINEAR))


def upsample_map(values: np.ndarray, height: int, width: int, factor: float) -> np.ndarray:
    """A float H' x W' map bilinearly resized to ``height`` x ``width`` and multiplied by ``factor``."""
    t = torch.from_numpy(np.ascontiguousarray(values, dtype=np.float32))[None, None]
    if tuple(t.shape[-2:]) != (height, width):
        t = F.interpolate(t, size=(height, width), mode="bilinear", align_corners=False)
    return (t[0, 0] * factor).numpy()


class ScaledPredictor(WrappingPredictor):
    """``base`` run on both images resized by ``scale``; its maps returned at the input size, in input pixels.

    The wrapped predictor is :attr:`inner` (:class:`~deeppruner.inference.predictor.WrappingPredictor`).
    """

    def __init__(self, base: Predictor, scale: float) -> None:
        if isinstance(scale, str):
            raise DeepPrunerInputError(f"ScaledPredictor: needs a number, got {scale!r} (AutoScaledPredictor is 'auto')")
        check_scale(scale)
        super().__init__(base)
        self.scale = float(scale)

    def scaled_size(self, height: int, width: int) -> tuple[int, int]:
        """The size both images are resized to (at least 1 px each way)."""
        return max(1, round(height * self.scale)), max(1, round(width * self.scale))

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """The wrapped predictor's network size for the resized images."""
        return self.inner.network_size(*self.scaled_size(height, width))

    def _back(self, maps: np.ndarray, height: int, width: int) -> np.ndarray:
        factor = width / maps.shape[-1]
        if maps.ndim == 2:
            return upsample_map(maps, height, width, factor)
        return np.stack([upsample_map(m, height, width, factor) for m in maps])

    def _scaled(self, run: Any, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int) -> tuple[np.ndarray, np.ndarray]:
        """``run`` (the inner ``predict`` or ``predict_candidates``) on the resized pair, its maps at the input size."""
        h, w = left_rgb.shape[:2]
        sh, sw = self.scaled_size(h, w)
        d, u = run(resize_image(left_rgb, sh, sw), resize_image(right_rgb, sh, sw), seed=seed)
        return self._back(d, h, w), self._back(u, h, w)

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The base's (disparity, uncertainty) of the resized pair, at the input size."""
        return self._scaled(self.inner.predict, left_rgb, right_rgb, seed)

    def predict_candidates(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The base's candidate maps of the resized pair, each at the input size."""
        return self._scaled(self.inner.predict_candidates, left_rgb, right_rgb, seed)

    def max_image_size(self) -> tuple[int, int] | None:
        """The base's limit, in input pixels."""
        limit = self.inner.max_image_size()
        return None if limit is None else (int(limit[0] / self.scale), int(limit[1] / self.scale))

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """The base's check, on the resized size."""
        self.inner.check_image_size(name, *self.scaled_size(height, width))


@dataclass(frozen=True)
class RangeProbeConfig:
    """Settings of ``--scale auto`` (:func:`probe_disparity_range`, :func:`choose_scale`).

    * ``reach``: the disparity (px) a pair run at its own size may reach, what the networks
      still match well; the embedded ones were trained mostly up to 128 px (their last
      fine-tunes also to 192) and degrade beyond about 144.  With the networks of 2026-12-25, 152-192 px (and a 97th
      percentile) did not beat 144 px / 95 on a fresh validation seed
      (``benchmarks/scale_large_disparity.py --reaches``, ``benchmarks/NOTES_train.md``).
    * ``shrunk_reach``: the same for the steps below 1 (px after scaling; None: ``reach``).
      Each step down costs more detail than the one before, so a shrunk pair pays for going
      further down only once its reach nears the networks' 192 px search range.  192 against
      144 on a fresh validation seed (5005): bad-2 and D1 lower on all four sets reaching 256
      and 320 px (-0.8 to -2.4 and -0.2 to -2.5 points), EPE lower on three
      (``benchmarks/scale_large_disparity.py --shrunk-reaches``, ``benchmarks/NOTES_train.md``).
    * ``quantile``: the percentile of the probe's disparities taken as the pair's reach (95:
      the nearest few percent of the scene may stay above ``reach``).
    * ``ladder``: the scales tried, largest first; the first that brings the reach within
      ``reach`` (scale 1) or ``shrunk_reach`` is used, else the last.
    * ``probe_width``: the width (px) the probe shrinks both images to, at most by
      ``probe_factor`` (a smaller image is shrunk by ``probe_factor``).
    * ``max_difference``: the left-right check (px at the probe's size) a probe pixel must pass.
    * ``min_valid``: below this share of probe pixels passing it, the probe has read nothing
      and the pair runs at its own size.
    """

    reach: float = 144.0
    shrunk_reach: float | None = 192.0
    quantile: float = 95.0
    ladder: tuple[float, ...] = (1.0, 0.75, 0.5, 0.375, 0.25, 0.1875, 0.125)
    probe_width: int = 384
    probe_factor: float = 0.5
    max_difference: float = 1.0
    min_valid: float = 0.05

    def __post_init__(self) -> None:
        ladder = self.ladder
        if (not self.reach > 0 or (self.shrunk_reach is not None and not self.shrunk_reach > 0)
                or not 0 < self.quantile <= 100 or not ladder or ladder[0] != 1.0
                or any(not 0 < b < a for a, b in zip(ladder, ladder[1:])) or self.probe_width < 32
                or not 0 < self.probe_factor <= 1 or self.max_difference < 0 or not 0 <= self.min_valid < 1):
            raise ValueError(f"RangeProbeConfig: reach > 0, shrunk_reach > 0 or None, 0 < quantile <= 100, "
                             f"a decreasing ladder from 1, probe_width >= 32, 0 < probe_factor <= 1, "
                             f"max_difference >= 0 and 0 <= min_valid < 1 are required, got {self}")


@dataclass(frozen=True)
class RangeEstimate:
    """What :func:`probe_disparity_range` read: ``disparity`` (input px; None when too few probe
    pixels passed the left-right check), ``valid`` (the share that did) and ``searched`` (the
    largest disparity the probe could see, input px)."""

    disparity: float | None
    valid: float
    searched: float


def probe_disparity_range(left_rgb: np.ndarray, right_rgb: np.ndarray,
                          config: RangeProbeConfig = RangeProbeConfig()) -> RangeEstimate:
    """How far a rectified H x W x 3 uint8 pair's disparities reach, in input pixels.

    Both images are shrunk to about ``config.probe_width`` px wide and matched by the package's
    SGM (ternary census, searching up to half the shrunk width, at most 192 px); of the pixels
    passing the left-right check, the ``config.quantile`` percentile, scaled back to the input,
    is the estimate.  It took 0.21 s on a 384x1248 pair whose default prediction took 5.6 s
    (about 4 %; 2 threads on the 2-core AVX512-BF16 EPYC, 2026-12-25, ``benchmarks/NOTES.md``).
    """
    from ..classical.sgm import SGMConfig, semi_global_matching

    h, w = left_rgb.shape[:2]
    factor = min(config.probe_factor, config.probe_width / w)
    ph, pw = max(8, round(h * factor)), max(8, round(w * factor))
    searched = max(16, min(192, round(pw / 2)))
    sgm = SGMConfig(max_disparity=searched, census_tolerance=2.0)
    disparity, difference = semi_global_matching(resize_image(left_rgb, ph, pw), resize_image(right_rgb, ph, pw),
                                                 sgm, max_difference=config.max_difference)
    valid = difference <= config.max_difference
    share = float(valid.mean())
    back = w / pw
    if share < config.min_valid:
        return RangeEstimate(None, share, searched * back)
    return RangeEstimate(float(np.percentile(disparity[valid], config.quantile)) * back, share, searched * back)


def choose_scale(estimate: RangeEstimate, config: RangeProbeConfig = RangeProbeConfig()) -> float:
    """The largest scale of ``config.ladder`` that brings ``estimate`` within ``config.reach``
    (scale 1) or ``config.shrunk_reach`` (the smaller steps); the last when none does, 1 when the
    probe read nothing."""
    if estimate.disparity is None:
        return 1.0
    shrunk = config.reach if config.shrunk_reach is None else config.shrunk_reach
    for scale in config.ladder:
        if estimate.disparity * scale <= (config.reach if scale == 1.0 else shrunk):
            return scale
    return config.ladder[-1]


class DisparityRangeNote(PredictionNote):
    """``--scale auto`` shrank a pair whose disparities reach beyond what the networks match well."""


class AutoScaledPredictor(WrappingPredictor):
    """``base`` run at the scale :func:`choose_scale` picks for each pair (``--scale auto``).

    A pair whose disparities the probe finds within ``config.reach`` runs at its own size, as
    without the wrapper; a farther-reaching one runs in a :class:`ScaledPredictor` and a
    :class:`DisparityRangeNote` says so.  Sizes are checked, and memory counted, at scale 1
    (the most a pair can need); a scale whose size the base refuses (a fixed-size ONNX export)
    is not chosen.  Inside :meth:`fixed_scale` every pair runs at the scale chosen for one (a
    video's frames).  The wrapped predictor is :attr:`inner`.
    """

    def __init__(self, base: Predictor, config: RangeProbeConfig = RangeProbeConfig()) -> None:
        super().__init__(base)
        self.probe_config = config
        self.fixed: Predictor | None = None

    def choose(self, left_rgb: np.ndarray, right_rgb: np.ndarray, every: str = "",
               stacklevel: int = 2) -> Predictor:
        """The predictor for this pair: :attr:`inner` itself, or a :class:`ScaledPredictor` of it
        and a :class:`DisparityRangeNote` saying so (``every`` names what else runs at that
        scale, e.g. ``"every frame"``; ``stacklevel`` as ``warnings.warn``'s, counted from the caller)."""
        h, w = left_rgb.shape[:2]
        estimate = probe_disparity_range(left_rgb, right_rgb, self.probe_config)
        scale = choose_scale(estimate, self.probe_config)
        if scale == 1.0:
            return self.inner
        scaled = ScaledPredictor(self.inner, scale)
        try:
            self.inner.check_image_size("image", *scaled.scaled_size(h, w))
        except DeepPrunerInputError:
            return self.inner
        what = f"{every} predicted" if every else "predicted"
        warnings.warn(DisparityRangeNote(
            f"disparities reach about {estimate.disparity:.0f} px, beyond the "
            f"{self.probe_config.reach:.0f} px the networks match well; {what} at --scale {scale:g} "
            "(--scale 1 keeps the input size)"), stacklevel=stacklevel)
        return scaled

    @contextmanager
    def fixed_scale(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> Iterator[float]:
        """Inside the block every pair runs at the scale chosen for this one (a video's first
        frame), so a video's frames do not switch between scales; yields that scale.  After
        the block each pair is probed again."""
        self.fixed = self.choose(left_rgb, right_rgb, every="every frame", stacklevel=4)
        try:
            yield getattr(self.fixed, "scale", 1.0)
        finally:
            self.fixed = None

    def _for(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> Predictor:
        return self.fixed if self.fixed is not None else self.choose(left_rgb, right_rgb, stacklevel=4)

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The base's (disparity, uncertainty) at the chosen scale, at the input size, in input pixels."""
        return self._for(left_rgb, right_rgb).predict(left_rgb, right_rgb, seed=seed)

    def predict_candidates(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The base's candidate maps at the chosen scale, each at the input size."""
        return self._for(left_rgb, right_rgb).predict_candidates(left_rgb, right_rgb, seed=seed)


def colour_top(predictor: Predictor) -> float:
    """The top (px) of the colour scale for ``predictor``'s maps: its network's ``max_disp``,
    over a fixed ``--scale`` (whose maps reach that much further); with ``auto``, where the
    scale varies by pair, the ``max_disp`` itself, the range most pairs keep."""
    return float(predictor.config.max_disp) / getattr(predictor, "scale", 1.0)


def colour_settings(predictor: Predictor, max_disp: float | None = None) -> dict[str, Any]:
    """The colour maps' settings of :class:`~deeppruner.inference.running.SaveOptions` for
    ``predictor``: ``max_disp`` (``--max-disp``; default :func:`colour_top`) and, with
    ``--scale auto`` and no ``--max-disp``, ``stretch_color`` (a pair it shrank reaches further)."""
    return {"max_disp": float(max_disp or colour_top(predictor)),
            "stretch_color": max_disp is None and is_auto_scaled(predictor)}


def is_auto_scaled(predictor: Predictor) -> bool:
    """Whether ``predictor`` or one it wraps (:attr:`WrappingPredictor.inner`, all the way
    down) is an :class:`AutoScaledPredictor`, i.e. runs with ``--scale auto``."""
    while predictor is not None:
        if isinstance(predictor, AutoScaledPredictor):
            return True
        predictor = vars(predictor).get("inner")  # not getattr: a wrapper passes unknown names on
    return False


def with_scale(predictor: Predictor, scale: Scale) -> Predictor:
    """``predictor`` as ``--scale`` asks: unchanged at 1, in a :class:`ScaledPredictor` below, in
    an :class:`AutoScaledPredictor` for ``"auto"``."""
    check_scale(scale)
    if scale == "auto":
        return AutoScaledPredictor(predictor)
    return predictor if scale == 1.0 else ScaledPredictor(predictor, float(scale))
