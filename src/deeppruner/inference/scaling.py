"""``--scale``: predict a pair at a reduced size and bring the maps back to the input's.

The networks search at most ``max_disp`` (192) pixels.  A large photograph (a 12-megapixel
pair, Middlebury at full size) has nearer points beyond that and needs more memory and time
than a laptop has; halving both images halves every disparity and quarters the work.
:class:`ScaledPredictor` resizes both views by ``scale`` (an antialiased bilinear filter), runs
the wrapped predictor and upsamples its disparity and uncertainty bilinearly to the input size,
multiplied by the horizontal size ratio, so the outputs stay in input pixels (the layout of
:class:`~deeppruner.inference.predictor.Predictor`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from ..errors import DeepPrunerInputError
from .predictor import Predictor, WrappingPredictor

__all__ = ["ScaledPredictor", "check_scale", "resize_image", "upsample_map", "with_scale"]


def check_scale(scale: float) -> None:
    """Refuse a ``--scale`` outside (0, 1] with a one-line :class:`~deeppruner.DeepPrunerInputError`."""
    if not (0.0 < scale <= 1.0):
        raise DeepPrunerInputError(f"--scale: must be above 0 and at most 1, got {scale:g}")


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


def with_scale(predictor: Predictor, scale: float) -> Predictor:
    """``predictor`` as ``--scale`` asks: unchanged at 1, in a :class:`ScaledPredictor` below."""
    check_scale(scale)
    return predictor if scale == 1.0 else ScaledPredictor(predictor, scale)
