"""The hole filling of ``benchmarks/sgbm_baseline.py`` (the SGBM comparison; OpenCV not needed here)."""

import numpy as np

from conftest import load_script

sgbm_baseline = load_script("benchmarks/sgbm_baseline.py")


def test_holes_take_the_smaller_nearest_valid_neighbour():
    disp = np.array([[-1.0, 5.0, -1.0, -1.0, 9.0, -1.0]], np.float32)
    out = sgbm_baseline.fill_holes(disp, disp < 0)
    # left border: only a right neighbour; inside: the background (smaller) side; right border: left one
    np.testing.assert_array_equal(out, [[5.0, 5.0, 5.0, 5.0, 9.0, 9.0]])


def test_valid_pixels_are_kept_and_empty_rows_become_zero():
    rng = np.random.default_rng(0)
    disp = rng.uniform(1, 50, (3, 40)).astype(np.float32)
    invalid = rng.random((3, 40)) < 0.3
    invalid[1] = True
    out = sgbm_baseline.fill_holes(disp, invalid)
    np.testing.assert_array_equal(out[~invalid], disp[~invalid])
    np.testing.assert_array_equal(out[1], 0.0)
    assert np.isfinite(out).all()


def test_edge_band_covers_a_few_pixels_each_side_of_a_disparity_jump():
    disp = np.full((20, 40), 10.0, np.float32)
    disp[:, 20:] = 30.0
    disp[0, 0] = np.nan  # invalid ground truth must not raise
    band = sgbm_baseline.edge_band(disp, width=4)
    cols = np.flatnonzero(band[10])
    assert cols.min() >= 14 and cols.max() <= 25 and {19, 20}.issubset(cols)
    assert not band[10, :10].any() and not band[10, 30:].any()
