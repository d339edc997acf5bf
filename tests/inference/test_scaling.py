"""``--scale``: both images resized, the maps brought back to the input size in input pixels."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner import DeepPrunerInputError
from deeppruner.inference.memory import estimate_memory_bytes
from deeppruner.inference.predictor import Predictor
from deeppruner.inference.scaling import ScaledPredictor, resize_image, upsample_map, with_scale


class _Ramp(Predictor):
    """Disparity = 0.1 x column at whatever size it is given; records that size."""

    config = None

    def __init__(self) -> None:
        self.sizes: list[tuple[int, int]] = []

    def predict(self, left_rgb, right_rgb, seed=0):
        assert left_rgb.shape == right_rgb.shape and left_rgb.dtype == np.uint8
        h, w = left_rgb.shape[:2]
        self.sizes.append((h, w))
        ramp = np.tile(0.1 * np.arange(w, dtype=np.float32), (h, 1))
        return ramp, np.ones((h, w), np.float32)

    def max_image_size(self):
        return (500, 1000)


def test_maps_come_back_at_the_input_size_in_input_pixels():
    base = _Ramp()
    rng = np.random.default_rng(0)
    left, right = (rng.integers(0, 256, (300, 640, 3), dtype=np.uint8) for _ in range(2))
    d, u = ScaledPredictor(base, 0.5).predict(left, right)
    assert base.sizes == [(150, 320)]
    assert d.shape == u.shape == (300, 640)
    # half-size column j = (x + 0.5) / 2 - 0.5 (pixel centres) holds 0.1 j, doubled into input pixels
    x = np.arange(640, dtype=np.float32)
    np.testing.assert_allclose(d[150, 10:-10], 0.1 * (x[10:-10] - 0.5), atol=1e-4)
    np.testing.assert_allclose(u, 2.0, atol=1e-6)  # widths are in pixels too


def test_sizes_limits_and_memory_are_counted_at_the_scaled_size():
    scaled = ScaledPredictor(_Ramp(), 0.25)
    assert scaled.scaled_size(1000, 3000) == (250, 750)
    assert scaled.network_size(1000, 3000) == (250, 750)
    assert scaled.max_image_size() == (2000, 4000)
    from deeppruner.network.config import DeepPrunerConfig

    config = DeepPrunerConfig.preset("fast-kitti")
    assert estimate_memory_bytes(config, *scaled.network_size(2000, 3000)) < \
        estimate_memory_bytes(config, 2000, 3000) / 8


def test_with_scale_and_its_checks():
    base = _Ramp()
    assert with_scale(base, 1.0) is base
    assert isinstance(with_scale(base, 0.5), ScaledPredictor)
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(DeepPrunerInputError, match="--scale: must be above 0 and at most 1"):
            with_scale(base, bad)


def test_resize_and_upsample_helpers():
    img = np.full((40, 60, 3), 77, np.uint8)
    assert resize_image(img, 40, 60) is img
    small = resize_image(img, 20, 30)
    assert small.shape == (20, 30, 3) and (small == 77).all()
    up = upsample_map(np.full((20, 30), 3.0, np.float32), 40, 60, 2.0)
    assert up.shape == (40, 60) and np.allclose(up, 6.0)
