"""Tests of deeppruner.evaluation.metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner.errors import DeepPrunerInputError
from deeppruner.evaluation.metrics import (aggregate, bad_pixel, compute_metrics, d1, epe,
                                           error_map_image, sparsification, write_error_map)

GT = np.array([[10.0, 100.0, 20.0, 50.0]], np.float32)
PRED = np.array([[10.5, 104.0, 24.0, 50.0]], np.float32)
#  errors: 0.5, 4 (< 5 % of 100, not D1), 4 (> 3 and > 1 px = 5 % of 20: D1), 0


def test_basic_metrics_by_hand():
    assert epe(PRED, GT) == pytest.approx((0.5 + 4 + 4 + 0) / 4)
    assert d1(PRED, GT) == pytest.approx(25.0)
    assert bad_pixel(PRED, GT, threshold=0.5) == pytest.approx(50.0)  # strictly greater
    assert bad_pixel(PRED, GT, threshold=3) == pytest.approx(50.0)
    valid = np.array([[True, False, True, False]])
    assert epe(PRED, GT, valid) == pytest.approx(2.25)
    assert d1(PRED, GT, valid) == pytest.approx(50.0)


def test_compute_metrics_regions():
    noc = np.array([[True, True, False, True]])
    fg = np.array([[False, False, True, True]])
    m = compute_metrics(PRED, GT, np.ones_like(noc), noc=noc, fg=fg)
    assert m["epe_all"] == pytest.approx(2.125) and m["d1_all"] == pytest.approx(25.0)
    assert m["epe_noc"] == pytest.approx(1.5) and m["d1_noc"] == pytest.approx(0.0)
    assert m["d1_fg"] == pytest.approx(50.0) and m["d1_bg"] == pytest.approx(0.0)
    assert m["bad0.5_all"] == 50.0 and m["bad1_all"] == 50.0 and m["bad4_all"] == 0.0
    assert m["bad2_fg"] == 50.0 and m["n_noc"] == 3 and m["n_fg"] == 2
    m = compute_metrics(PRED, GT, max_disp=60)
    assert m["n_all"] == 3 and m["epe_all"] == pytest.approx(1.5)
    # an empty sub-region is left out rather than reported as NaN
    m = compute_metrics(PRED, GT, fg=np.zeros((1, 4), bool))
    assert "d1_fg" not in m and m["d1_bg"] == pytest.approx(25.0)
    assert all(np.isfinite(v) for v in m.values())


def test_all_invalid_raises():
    for fn in (epe, d1, bad_pixel):
        with pytest.raises(DeepPrunerInputError, match="no valid"):
            fn(PRED, GT, np.zeros((1, 4), bool))
    with pytest.raises(DeepPrunerInputError, match="no valid"):
        compute_metrics(PRED, np.full((1, 4), np.nan, np.float32))
    with pytest.raises(ValueError):  # DeepPrunerInputError is a ValueError
        sparsification(PRED, GT, PRED, np.zeros((1, 4), bool))
    with pytest.raises(DeepPrunerInputError):
        epe(PRED[:, :3], GT)


def test_non_finite_prediction_counts_as_error():
    pred = PRED.copy()
    pred[0, 0] = np.nan
    pred[0, 3] = np.inf
    # errors: nan -> counted at 1e6, 4, 4, inf -> 1e6; D1 outliers: the two non-finite and the third
    assert d1(pred, GT) == pytest.approx(75.0)
    assert epe(pred, GT) == pytest.approx((1e6 + 4 + 4 + 1e6) / 4)
    assert bad_pixel(pred, GT, threshold=3) == pytest.approx(100.0)
    assert bad_pixel(pred, GT, threshold=5) == pytest.approx(50.0)
    m = compute_metrics(pred, GT)
    assert m["epe_all"] == pytest.approx((1e6 + 4 + 4 + 1e6) / 4) and m["d1_all"] == pytest.approx(75.0)
    assert m["bad0.5_all"] == pytest.approx(100.0) and m["bad4_all"] == pytest.approx(50.0)


def test_sparsification_by_hand():
    gt = np.zeros((1, 4), np.float32)
    pred = np.array([[1.0, 2.0, 3.0, 4.0]], np.float32)  # errors 1, 2, 3, 4
    good = sparsification(pred, gt, uncertainty=pred, fractions=[0, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(good.curve, [2.5, 2.0, 1.5, 1.0])
    np.testing.assert_allclose(good.oracle, good.curve)
    assert good.ause == pytest.approx(0.0)
    bad = sparsification(pred, gt, uncertainty=-pred, fractions=[0, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(bad.curve, [2.5, 3.0, 3.5, 4.0])
    # trapezoid of (0, 1, 2, 3) over step 0.25 = 1.125, divided by the span 0.75
    assert bad.ause == pytest.approx(1.5)
    assert good.reduction_at(0.25) == pytest.approx(20.0)
    assert good.reduction_at(0.125) == pytest.approx(10.0)  # interpolated
    gt = np.array([[10.0, 10.0, 10.0, 10.0]], np.float32)
    pred = np.array([[10.0, 14.0, 10.5, 20.0]], np.float32)  # D1 outliers: 2nd and 4th
    s = sparsification(pred, gt, np.array([[0.1, 0.9, 0.3, 0.2]]), metric="d1",
                       fractions=[0, 0.25, 0.5])
    np.testing.assert_allclose(s.curve, [50.0, 100.0 / 3, 50.0])
    np.testing.assert_allclose(s.oracle, [50.0, 100.0 / 3, 0.0])
    assert len(sparsification(pred, gt, pred).fractions) == 50


def test_aggregate_mean_and_pooled():
    a = {"epe_all": 1.0, "n_all": 1}
    b = {"epe_all": 3.0, "n_all": 3, "d1_fg": 10.0, "n_fg": 2}
    out = aggregate([a, b])
    assert out["mean"]["epe_all"] == 2.0 and out["pooled"]["epe_all"] == 2.5
    assert out["mean"]["d1_fg"] == 10.0
    with pytest.raises(DeepPrunerInputError):
        aggregate([])


def test_error_map(tmp_path):
    img = error_map_image(PRED, GT, np.array([[True, True, True, False]]))
    assert img.shape == (1, 4, 3) and img.dtype == np.uint8
    assert (img[0, 3] == 0).all() and not np.array_equal(img[0, 0], img[0, 1])
    write_error_map(tmp_path / "e.png", PRED, GT)
    assert (tmp_path / "e.png").stat().st_size > 0


def test_plot_sparsification(tmp_path):
    pytest.importorskip("matplotlib")
    from deeppruner.evaluation.metrics import plot_sparsification

    s = sparsification(PRED, GT, np.abs(PRED - GT))
    plot_sparsification(s, tmp_path / "sp.png")
    assert (tmp_path / "sp.png").read_bytes()[:4] == b"\x89PNG"


def test_d1_thresholds_are_strict():
    """KITTI D1: error > 3 px AND > 5 % of the truth, both strictly."""
    gt = np.array([[10.0, 100.0, 100.0, 100.0]], np.float32)
    pred = gt + np.array([[3.0, 5.0, 5.5, 2.9]], np.float32)
    # 3 px at 10 px: not > 3; 5 px at 100: not > 5 %; 5.5 px: outlier; 2.9 px: no
    assert d1(pred, gt) == pytest.approx(25.0)
    assert bad_pixel(pred, gt, threshold=3.0) == pytest.approx(50.0)


def test_sparsification_values_and_ause_span_by_hand():
    gt = np.zeros((1, 4), np.float32)
    pred = np.array([[1.0, 2.0, 3.0, 4.0]], np.float32)  # errors 1, 2, 3, 4
    # Worst possible uncertainty (most certain = largest error), fractions not starting at 0.
    s = sparsification(pred, gt, uncertainty=-pred, fractions=[0.25, 0.5, 0.75])
    np.testing.assert_allclose(s.curve, [3.0, 3.5, 4.0])     # means of the 3, 2, 1 kept
    np.testing.assert_allclose(s.oracle, [2.0, 1.5, 1.0])
    # trapezoid of (1, 2, 3) over 0.25..0.75 is 1.0, divided by the span 0.5
    assert s.ause == pytest.approx(2.0)
    assert s.reduction_at(0.5) == pytest.approx(100 * (3.0 - 3.5) / 3.0)
    flat = sparsification(gt + 0.0, gt, uncertainty=pred, fractions=[0, 0.5])
    assert flat.reduction_at(0.5) == 0.0  # a zero curve has nothing to reduce
    broken = pred.copy()
    broken[0, 0] = np.nan  # counted as a 1e6 px error, most uncertain
    s = sparsification(broken, gt, uncertainty=pred, fractions=[0.0])
    assert s.curve[0] == pytest.approx((1e6 + 2 + 3 + 4) / 4)


def test_error_map_colours_follow_the_bins():
    from deeppruner.evaluation.metrics import _ERROR_BINS, _ERROR_COLOURS

    gt = np.full((1, 4), 10.0, np.float32)
    pred = gt + np.array([[0.3, 2.5, 40.0, 0.0]], np.float32)
    valid = np.array([[True, True, True, False]])
    image = error_map_image(pred, gt, valid)
    assert image.shape == (1, 4, 3) and image.dtype == np.uint8
    expected = [int(np.searchsorted(_ERROR_BINS, e, side="right") - 1) for e in (0.3, 2.5, 40.0)]
    assert expected == [1, 4, len(_ERROR_BINS) - 1]
    for x, k in enumerate(expected):
        np.testing.assert_array_equal(image[0, x], _ERROR_COLOURS[k])
    np.testing.assert_array_equal(image[0, 3], [0, 0, 0])


def test_metric_names_bad3_and_default_threshold():
    from deeppruner.evaluation.metrics import METRIC_NAMES

    assert METRIC_NAMES == ("epe", "d1", "bad0.5", "bad1", "bad2", "bad3", "bad4")
    m = compute_metrics(PRED, GT)  # errors 0.5, 4, 4, 0
    assert sorted(k for k in m if k.endswith("_all") and not k.startswith("n_")) == \
        sorted(f"{name}_all" for name in METRIC_NAMES)
    assert m["bad3_all"] == 50.0 and m["bad4_all"] == 0.0  # 4 px is not > 4
    assert bad_pixel(PRED, GT) == 50.0  # the default threshold is 3 px (4 px would give 0)


def test_non_finite_prediction_is_exactly_a_1e6_error():
    pred = PRED.copy()
    pred[0, 0] = np.nan
    exact = (1e6 + 4 + 4 + 0) / 4
    assert epe(pred, GT) == pytest.approx(exact, rel=0, abs=1e-9)
    assert compute_metrics(pred, GT)["epe_all"] == pytest.approx(exact, rel=0, abs=1e-9)
    s = sparsification(pred, GT, uncertainty=np.zeros((1, 4)), fractions=[0.0])
    assert s.curve[0] == pytest.approx(exact, rel=0, abs=1e-9)


def test_max_disp_excludes_the_bound_itself():
    m = compute_metrics(PRED, GT, max_disp=50.0)  # GT 10, 100, 20, 50: only 10 and 20 are < 50
    assert m["n_all"] == 2 and m["epe_all"] == pytest.approx((0.5 + 4) / 2)


@pytest.mark.parametrize("fractions", [[1.0], [0.0, 1.0], [-0.1, 0.5], [0.0, 2.5], []])
def test_sparsification_fractions_outside_0_1_are_refused(fractions):
    with pytest.raises(DeepPrunerInputError, match=r"fractions must lie in \[0, 1\)"):
        sparsification(PRED, GT, PRED, fractions=fractions)


def test_ause_of_one_and_of_two_fractions():
    gt = np.zeros((1, 4), np.float32)
    pred = np.array([[1.0, 2.0, 3.0, 4.0]], np.float32)  # errors 1, 2, 3, 4
    one = sparsification(pred, gt, uncertainty=-pred, fractions=[0.5])
    # curve keeps 4, 3 (mean 3.5), oracle keeps 1, 2 (mean 1.5): one point, AUSE = the gap
    assert one.curve.tolist() == [3.5] and one.oracle.tolist() == [1.5] and one.ause == 2.0
    two = sparsification(pred, gt, uncertainty=-pred, fractions=[0.0, 0.5])
    # gaps 0 and 2: trapezoid 0.5, span 0.5 -> 1.0 (not the first gap, 0)
    assert two.ause == pytest.approx(1.0)


def test_error_map_bin_edges():
    """Each documented edge starts the next colour; just below it is still the previous one."""
    from deeppruner.evaluation.metrics import _ERROR_COLOURS

    edges = [0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 16.0, 32.0]
    errors = [0.0] + [e for edge in edges[1:] for e in (edge - 0.01, edge)] + [1000.0, np.nan]
    expected = [0] + [j for k in range(1, 10) for j in (k - 1, k)] + [9, 9]
    gt = np.full((1, len(errors)), 10.0)
    pred = gt + np.array([errors])
    image = error_map_image(pred, gt)
    assert len({tuple(c) for c in _ERROR_COLOURS}) == 10  # ten distinct colours
    for x, k in enumerate(expected):
        np.testing.assert_array_equal(image[0, x], _ERROR_COLOURS[k], err_msg=f"error {errors[x]}")


def test_plot_sparsification_draws_percent_axes_and_follows_the_suffix(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from deeppruner.evaluation.metrics import plot_sparsification

    made = []
    real_subplots = plt.subplots

    def recording_subplots(*args, **kwargs):
        fig, ax = real_subplots(*args, **kwargs)
        made.append(ax)
        return fig, ax

    monkeypatch.setattr(plt, "subplots", recording_subplots)
    s = sparsification(PRED, GT, np.abs(PRED - GT), fractions=[0.0, 0.25, 0.5])
    plot_sparsification(s, tmp_path / "sp.svg", labels=["ours"])
    assert b"<svg" in (tmp_path / "sp.svg").read_bytes()[:500]  # the suffix picks the format
    ax = made[-1]
    curve, oracle = ax.get_lines()
    np.testing.assert_allclose(curve.get_xdata(), [0.0, 25.0, 50.0])  # percent removed
    np.testing.assert_allclose(curve.get_ydata(), s.curve)
    np.testing.assert_allclose(oracle.get_xdata(), [0.0, 25.0, 50.0])
    np.testing.assert_allclose(oracle.get_ydata(), s.oracle)
    assert curve.get_label() == f"ours (AUSE {s.ause:.3g})" and oracle.get_label() == "ours oracle"
    assert ax.get_ylabel() == "EPE (px)"
    plot_sparsification(sparsification(PRED, GT, PRED, metric="d1"), tmp_path / "d1.png")
    assert made[-1].get_ylabel() == "D1 (%)"
    assert (tmp_path / "d1.png").read_bytes()[:4] == b"\x89PNG"
