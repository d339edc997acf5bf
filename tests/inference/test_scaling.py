"""``--scale``: both images resized, the maps brought back to the input size in input pixels."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner import DeepPrunerInputError
from deeppruner.inference.memory import estimate_memory_bytes
from deeppruner.inference.predictor import Predictor
from deeppruner.inference.notes import prediction_notes
from deeppruner.inference.scaling import (AutoScaledPredictor, DisparityRangeNote, RangeEstimate, RangeProbeConfig,
                                          ScaledPredictor, check_scale, choose_scale, colour_settings, colour_top,
                                          is_auto_scaled, parse_scale, probe_disparity_range, resize_image,
                                          upsample_map, with_scale)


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


def _shifted_pair(shift: int, height: int = 256, width: int = 768, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fronto-parallel pair: every left pixel x is the right view's x - ``shift``."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (height // 2, (width + shift) // 2 + 1, 3), dtype=np.uint8)
    texture = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[:height]  # 2x2 cells survive the probe's 1/2
    return np.ascontiguousarray(texture[:, :width]), np.ascontiguousarray(texture[:, shift:shift + width])


@pytest.mark.parametrize("shift", [60, 200])
def test_the_probe_reads_how_far_the_disparities_reach(shift):
    left, right = _shifted_pair(shift)
    found = probe_disparity_range(left, right)
    assert found.valid > 0.5 and found.searched >= 2 * 192 - 1  # 768 px wide: probed at 1/2, up to 192
    assert abs(found.disparity - shift) <= 3, found


def test_choose_scale_takes_the_largest_ladder_step_within_reach():
    def at(d):
        return choose_scale(RangeEstimate(d, 0.9, 384.0))

    assert at(60.0) == 1.0 and at(144.0) == 1.0
    # below scale 1 the shrunk reach (192 px after scaling) holds
    assert at(150.0) == 0.75 and at(256.0) == 0.75 and at(260.0) == 0.5 and at(384.0) == 0.5
    assert at(400.0) == 0.375 and at(5000.0) == 0.125  # beyond the ladder: its last step
    assert choose_scale(RangeEstimate(None, 0.01, 384.0)) == 1.0  # the probe read nothing: unchanged
    assert choose_scale(RangeEstimate(200.0, 0.9, 384.0), RangeProbeConfig(reach=250.0)) == 1.0
    for bad in (dict(reach=0.0), dict(quantile=0.0), dict(ladder=(0.5, 0.25)), dict(ladder=(1.0, 1.0)),
                dict(probe_factor=1.5), dict(min_valid=1.0)):
        with pytest.raises(ValueError, match="RangeProbeConfig"):
            RangeProbeConfig(**bad)


def test_a_shrunk_reach_lets_a_shrunk_pair_keep_more_of_its_disparities():
    config = RangeProbeConfig(reach=144.0, shrunk_reach=192.0)

    def at(d):
        return choose_scale(RangeEstimate(d, 0.9, 512.0), config)

    assert at(144.0) == 1.0 and at(145.0) == 0.75  # scale 1 still stops at the reach
    assert at(256.0) == 0.75 and at(257.0) == 0.5 and at(384.0) == 0.5 and at(385.0) == 0.375
    assert choose_scale(RangeEstimate(256.0, 0.9, 512.0), RangeProbeConfig(shrunk_reach=None)) == 0.5
    with pytest.raises(ValueError, match="shrunk_reach"):
        RangeProbeConfig(shrunk_reach=0.0)


def test_auto_scale_shrinks_only_far_reaching_pairs_and_says_so():
    base = _Ramp()
    auto = with_scale(base, "auto")
    assert isinstance(auto, AutoScaledPredictor)
    near, far = _shifted_pair(60), _shifted_pair(200)
    with prediction_notes() as notes:
        d, u = auto.predict(*near)
    assert notes == [] and base.sizes == [(256, 768)] and d.shape == (256, 768)
    with prediction_notes() as notes:
        d, u = auto.predict(*far)
    # 200 px x 0.75 <= 192, the shrunk reach
    assert base.sizes[-1] == (192, 576) and d.shape == u.shape == (256, 768)
    assert len(notes) == 1 and isinstance(notes[0], DisparityRangeNote)
    assert "about 200 px" in str(notes[0]) and "--scale 0.75" in str(notes[0])


def test_fixed_scale_keeps_one_scale_for_every_pair_inside_the_block():
    base = _Ramp()
    auto = AutoScaledPredictor(base)
    with prediction_notes() as notes, auto.fixed_scale(*_shifted_pair(200)) as scale:
        assert scale == 0.75
        auto.predict(*_shifted_pair(60))  # a near pair, still at the fixed 3/4: no new probe, no note
    assert len(notes) == 1 and "every frame predicted at --scale 0.75" in str(notes[0])
    assert base.sizes == [(192, 576)]
    auto.predict(*_shifted_pair(60))  # after the block: probed again, at its own size
    assert base.sizes[-1] == (256, 768)


def test_auto_scale_does_not_choose_a_size_the_base_refuses():
    class _FixedSize(_Ramp):
        def check_image_size(self, name, height, width):
            if (height, width) != (256, 768):
                raise DeepPrunerInputError(f"{name}: this export runs at 768x256 only")

    base = _FixedSize()
    with prediction_notes() as notes:
        AutoScaledPredictor(base).predict(*_shifted_pair(200))
    assert notes == [] and base.sizes == [(256, 768)]


def test_parse_and_check_scale():
    assert parse_scale("auto") == "auto" and parse_scale(" AUTO ") == "auto" and parse_scale("0.5") == 0.5
    assert parse_scale("half") == "half"  # left for check_scale's one-line error
    check_scale("auto")
    with pytest.raises(DeepPrunerInputError, match="--scale: must be 'auto' or a number above 0 and at most 1, got 'half'"):
        check_scale("half")
    with pytest.raises(DeepPrunerInputError, match="needs a number"):
        ScaledPredictor(_Ramp(), "auto")


def test_the_colour_top_follows_a_fixed_scale_only():
    class _Config:
        max_disp = 192

    base = _Ramp()
    base.config = _Config()
    assert colour_top(base) == 192.0
    assert colour_top(with_scale(base, 0.5)) == 384.0
    assert colour_top(with_scale(base, "auto")) == 192.0
    assert colour_settings(with_scale(base, "auto")) == {"max_disp": 192.0, "stretch_color": True}
    assert colour_settings(with_scale(base, "auto"), 250.0) == {"max_disp": 250.0, "stretch_color": False}
    assert colour_settings(with_scale(base, 0.5)) == {"max_disp": 384.0, "stretch_color": False}


def test_a_textureless_pair_runs_at_its_own_size():
    flat = np.full((256, 768, 3), 128, np.uint8)  # every disparity matches equally: SGM keeps 0
    base = _Ramp()
    with prediction_notes() as notes:
        AutoScaledPredictor(base).predict(flat, flat.copy())
    assert notes == [] and base.sizes == [(256, 768)]


def test_too_few_pixels_passing_the_check_reads_as_nothing():
    rng = np.random.default_rng(0)
    a, b = (np.repeat(np.repeat(rng.integers(0, 256, (128, 384, 3), dtype=np.uint8), 2, 0), 2, 1) for _ in range(2))
    loose = probe_disparity_range(a, b)  # unrelated views: SGM's smooth guesses pass the check at times
    assert 0.05 < loose.valid < 0.9 and loose.disparity is not None
    strict = probe_disparity_range(a, b, RangeProbeConfig(min_valid=0.9))
    assert strict.disparity is None and strict.valid == loose.valid and choose_scale(strict) == 1.0


def test_is_auto_scaled_sees_through_the_wrappers():
    from deeppruner.inference.alignment import with_alignment

    base = _Ramp()
    assert is_auto_scaled(with_alignment(with_scale(base, "auto"), "auto"))
    assert not is_auto_scaled(with_alignment(with_scale(base, 0.5), "auto")) and not is_auto_scaled(base)


def test_a_stretched_colour_scale_grows_only_past_max_disp():
    from deeppruner.inference.running import SaveOptions

    far = np.tile(np.linspace(0.0, 300.0, 1000, dtype=np.float32), (4, 1))
    near = far * 0.5  # up to 150 px: within the fixed top
    assert SaveOptions(max_disp=192.0).color_top(far) == 192.0  # fixed unless asked
    stretched = SaveOptions(max_disp=192.0, stretch_color=True)
    assert stretched.color_top(near) == 192.0
    assert stretched.color_top(far) == pytest.approx(np.percentile(far, 99.5))
    far[0, :10] = np.nan
    assert 290.0 < stretched.color_top(far) <= 300.0
    assert stretched.color_top(np.full((2, 2), np.nan, np.float32)) == 192.0
