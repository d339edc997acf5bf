"""The weighted median filter after the network (``--filter median``, the product default)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner.errors import DeepPrunerInputError
from deeppruner.evaluation.metrics import bad_pixel, epe
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.filtering import MedianFilterConfig, filter_disparity, weighted_median_filter
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.pairs import read_pair
from deeppruner.inference.predictor import FilteredPredictor, TorchPredictor
from deeppruner.io import read_kitti_disparity


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(a, dtype=np.float32))


def _brute_force(disp: np.ndarray, img: np.ndarray, unc: np.ndarray | None, cfg: MedianFilterConfig) -> np.ndarray:
    """Lower weighted median by sorting every window: the definition the filter must meet."""
    h, w = disp.shape
    r = cfg.radius
    dp = np.pad(disp, r, mode="edge")
    ip = np.pad(img.astype(np.float64), ((r, r), (r, r), (0, 0)), mode="edge")
    up = np.pad(unc, r, mode="edge") if unc is not None else None
    out = np.empty_like(disp)
    for y in range(h):
        for x in range(w):
            vals, ws = [], []
            for dy, dx in cfg.offsets:
                vals.append(dp[y + r + dy, x + r + dx])
                logw = -((ip[y + r + dy, x + r + dx] - ip[y + r, x + r]) ** 2).sum() / (2 * cfg.sigma_color ** 2)
                if up is not None and cfg.sigma_uncertainty is not None:
                    logw -= up[y + r + dy, x + r + dx] / cfg.sigma_uncertainty
                ws.append(logw)
            order = np.argsort(vals, kind="stable")
            v = np.array(vals)[order]
            wt = np.exp(np.array(ws)[order] - max(ws))
            out[y, x] = v[np.searchsorted(np.cumsum(wt), wt.sum() / 2)]
    return out


@pytest.mark.parametrize("with_unc", [False, True])
def test_equals_the_sorted_weighted_median(with_unc):
    rng = np.random.default_rng(0)
    disp = rng.uniform(0, 60, (12, 17)).astype(np.float32)
    img = rng.integers(0, 256, (12, 17, 3), dtype=np.uint8)
    unc = rng.uniform(0, 20, (12, 17)).astype(np.float32) if with_unc else None
    cfg = MedianFilterConfig(radius=4, step=2, sigma_color=40.0, iterations=40, tile_rows=5)
    got = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None],
                                 None if unc is None else _t(unc)[None, None], cfg)[0, 0].numpy()
    want = _brute_force(disp, img, unc, cfg)
    # Float32 weights against float64 ones can tip a near-tie; everything else is identical.
    assert (got == want).mean() > 0.98
    assert np.isin(got, disp).all()  # always one of the input's own disparities


def test_default_iterations_stay_within_a_tenth_of_a_pixel():
    rng = np.random.default_rng(1)
    disp = np.cumsum(rng.normal(0, 3, (20, 30)), axis=1).astype(np.float32) + 60
    img = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    cfg = MedianFilterConfig(radius=6, step=3)
    got = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None], None, cfg)[0, 0].numpy()
    want = _brute_force(disp, img, None, cfg)
    span = disp.max() - disp.min()
    assert np.abs(got - want).max() <= span / 2 ** cfg.iterations + 1e-4
    assert np.isin(got, disp).all()


def test_a_blurred_depth_edge_snaps_to_the_colour_edge():
    # Foreground (50 px, red) left of column 40, background (10 px, blue) right of it; the map
    # ramps across 8 px as bilinear upsampling leaves it.
    h, w, edge = 40, 80, 40
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :edge, 0] = 200
    img[:, edge:, 2] = 200
    x = np.arange(w, dtype=np.float32)
    disp = np.broadcast_to(np.interp(x, [edge - 4, edge + 4], [50, 10]), (h, w)).astype(np.float32)
    out = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None])[0, 0].numpy()
    truth = np.where(x < edge, 50.0, 10.0)
    assert np.abs(disp - truth).max() > 15  # the ramp was wrong
    np.testing.assert_allclose(out, np.broadcast_to(truth, (h, w)), atol=1e-5)


def test_uncertain_neighbours_count_less():
    # One colour everywhere: 60 % of the pixels say 20 px but are unsure, 40 % say 30 px, sure.
    h, w = 30, 30
    rng = np.random.default_rng(2)
    unsure = rng.random((h, w)) < 0.6
    disp = np.where(unsure, 20.0, 30.0).astype(np.float32)
    unc = np.where(unsure, 40.0, 1.0).astype(np.float32)
    img = _t(np.full((h, w, 3), 128, np.uint8)).permute(2, 0, 1)[None]
    with_unc = weighted_median_filter(_t(disp)[None, None], img, _t(unc)[None, None])[0, 0].numpy()
    by_count = weighted_median_filter(_t(disp)[None, None], img, _t(unc)[None, None],
                                      MedianFilterConfig(sigma_uncertainty=None))[0, 0].numpy()
    assert (with_unc == 30.0).mean() > 0.95
    assert (by_count == 20.0).mean() > 0.9


def test_dissimilar_neighbours_leave_each_pixel_alone_without_underflow():
    # A tiny colour sigma gives every neighbour weight exp(-huge) = 0 in float32, and a large
    # uncertainty would make even the centre's weight underflow without the rescaling.
    rng = np.random.default_rng(3)
    disp = rng.uniform(0, 100, (16, 24)).astype(np.float32)
    img = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    unc = np.full((16, 24), 5000.0, np.float32)
    out = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None], _t(unc)[None, None],
                                 MedianFilterConfig(sigma_color=1e-3, sigma_uncertainty=1.0))[0, 0].numpy()
    np.testing.assert_array_equal(out, disp)


def test_batches_are_filtered_independently():
    rng = np.random.default_rng(4)
    disp = _t(rng.uniform(0, 40, (2, 1, 24, 32)))
    img = _t(rng.integers(0, 256, (2, 3, 24, 32)))
    both = weighted_median_filter(disp, img)
    for i in range(2):
        torch.testing.assert_close(both[i:i + 1], weighted_median_filter(disp[i:i + 1], img[i:i + 1]))


def test_the_window_is_symmetric_and_holds_the_centre():
    for radius, step in ((12, 3), (4, 3), (5, 2), (0, 1)):
        offsets = MedianFilterConfig(radius=radius, step=step).offsets
        assert (0, 0) in offsets and len(offsets) == len(set(offsets)) == (2 * (radius // step) + 1) ** 2
        assert set(offsets) == {(-dy, -dx) for dy, dx in offsets}
        assert all(abs(dy) <= radius and abs(dx) <= radius and dy % step == 0 for dy, dx in offsets)


def test_numpy_entry_point_and_median_hook():
    rng = np.random.default_rng(5)
    disp = rng.uniform(0, 50, (20, 28)).astype(np.float32)
    img = rng.integers(0, 256, (20, 28, 3), dtype=np.uint8)
    unc = rng.uniform(0, 10, (20, 28)).astype(np.float32)
    want = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None], _t(unc)[None, None])
    np.testing.assert_array_equal(filter_disparity(disp, img, unc), want[0, 0].numpy())
    # median_of replaces only the median search: the centre value gives the input back.
    centre = weighted_median_filter(_t(disp)[None, None], _t(img).permute(2, 0, 1)[None], _t(unc)[None, None],
                                    median_of=lambda c, w, it: c[len(c) // 2])
    np.testing.assert_array_equal(centre[0, 0].numpy(), disp)


def _sorted_joint_median(maps: np.ndarray, img: np.ndarray, unc: np.ndarray, cfg: MedianFilterConfig,
                         log_weights: tuple[float, ...]) -> np.ndarray:
    """The definition of the M-map filter by sorting: candidates are every map's share of the
    window (:meth:`MedianFilterConfig.offsets_of_map`), weights its colour, its own uncertainty
    and its map's log weight."""
    m, h, w = maps.shape
    r = cfg.radius
    dp = np.pad(maps, ((0, 0), (r, r), (r, r)), mode="edge")
    up = np.pad(unc, ((0, 0), (r, r), (r, r)), mode="edge")
    ip = np.pad(img.astype(np.float64), ((r, r), (r, r), (0, 0)), mode="edge")
    want = np.empty((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            vals, ws = [], []
            for k in range(m):
                for dy, dx in cfg.offsets_of_map(k, m):
                    vals.append(dp[k, y + r + dy, x + r + dx])
                    col = ((ip[y + r + dy, x + r + dx] - ip[y + r, x + r]) ** 2).sum()
                    ws.append(log_weights[k] - col / (2 * cfg.sigma_color ** 2)
                              - up[k, y + r + dy, x + r + dx] / cfg.sigma_uncertainty)
            order = np.argsort(vals, kind="stable")
            v, wt = np.array(vals)[order], np.exp(np.array(ws)[order] - max(ws))
            want[y, x] = v[np.searchsorted(np.cumsum(wt), wt.sum() / 2)]
    return want


def _two_random_maps(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (rng.uniform(0, 60, (2, 10, 13)).astype(np.float32),
            rng.integers(0, 256, (10, 13, 3), dtype=np.uint8),
            rng.uniform(0, 20, (2, 10, 13)).astype(np.float32))


def test_several_maps_are_one_median_over_all_their_windows():
    maps, img, unc = _two_random_maps(6)
    cfg = MedianFilterConfig(radius=4, step=2, sigma_color=40.0, iterations=40, tile_rows=4, interleave=False)
    got = filter_disparity(maps, img, unc, cfg)
    assert (got == _sorted_joint_median(maps, img, unc, cfg, (0.0, 0.0))).mean() > 0.98
    assert np.isin(got, maps).all()
    # A second map that is the first one again changes nothing (every weight doubles).
    np.testing.assert_array_equal(filter_disparity(np.stack([maps[0]] * 2), img, np.stack([unc[0]] * 2), cfg),
                                  filter_disparity(maps[0], img, unc[0], cfg))


def test_map_weights_scale_each_maps_candidates():
    maps, img, unc = _two_random_maps(8)
    cfg = MedianFilterConfig(radius=4, step=2, sigma_color=40.0, iterations=40, tile_rows=4)
    weights = (0.2, 1.5)
    got = filter_disparity(maps, img, unc, cfg, map_weights=weights)
    want = _sorted_joint_median(maps, img, unc, cfg, tuple(np.log(weights)))
    assert (got == want).mean() > 0.98
    assert (got != filter_disparity(maps, img, unc, cfg)).mean() > 0.05  # the weights matter
    # A weight exp(-o / sigma_uncertainty) is the same as widening that map's ranges by o px.
    wider = unc.copy()
    wider[0] += 5.0
    np.testing.assert_array_equal(filter_disparity(maps, img, unc, cfg, map_weights=(np.exp(-0.5), 1.0)),
                                  filter_disparity(maps, img, wider, cfg))
    # Only ratios count, and one map has nothing to weigh against.
    np.testing.assert_array_equal(filter_disparity(maps, img, unc, cfg, map_weights=(0.4, 3.0)), got)
    np.testing.assert_array_equal(filter_disparity(maps[0], img, unc[0], cfg, map_weights=(0.1,)),
                                  filter_disparity(maps[0], img, unc[0], cfg))
    for bad in ((1.0,), (1.0, 0.0), (1.0, -2.0), (1.0, float("nan"))):
        with pytest.raises(ValueError, match="map_weights must be 2 finite positive"):
            filter_disparity(maps, img, unc, cfg, map_weights=bad)


def test_interleaving_deals_the_window_to_the_maps_and_keeps_each_centre():
    cfg = MedianFilterConfig()
    assert cfg.offsets_of_map(0, 1) == cfg.offsets
    for m in (2, 3):
        shares = [cfg.offsets_of_map(k, m) for k in range(m)]
        assert all((0, 0) in share for share in shares)
        assert set().union(*shares) == set(cfg.offsets)
        assert sum(len(share) for share in shares) == len(cfg.offsets) + m - 1  # disjoint but the centre
    assert MedianFilterConfig(interleave=False).offsets_of_map(1, 2) == cfg.offsets
    # Interleaved, two maps cost what one does and give one of their own values.
    rng = np.random.default_rng(7)
    maps = rng.uniform(0, 60, (2, 24, 30)).astype(np.float32)
    img = rng.integers(0, 256, (24, 30, 3), dtype=np.uint8)
    out = filter_disparity(maps, img, rng.uniform(0, 5, (2, 24, 30)).astype(np.float32))
    assert np.isin(out, maps).all() and np.isin(out, maps[0]).any() and np.isin(out, maps[1]).any()


def test_bad_shapes_and_settings_are_refused():
    disp, img = torch.zeros(1, 1, 8, 8), torch.zeros(1, 3, 8, 8)
    with pytest.raises(ValueError, match="disparity must be"):
        weighted_median_filter(disp[0], img)
    with pytest.raises(ValueError, match="disparity must be"):
        weighted_median_filter(disp[:, :0], img)
    with pytest.raises(ValueError, match="image must be"):
        weighted_median_filter(disp, img[:, :1])
    with pytest.raises(ValueError, match="uncertainty must"):
        weighted_median_filter(disp, img, torch.zeros(1, 1, 4, 4))
    with pytest.raises(ValueError, match="sigmas"):
        MedianFilterConfig(sigma_color=0)
    with pytest.raises(ValueError, match="step"):
        MedianFilterConfig(step=0)


def test_load_predictor_filters_by_default_and_not_when_asked():
    plain = load_predictor("fast-kitti", precision="exact", filter="none", align="off", scale=1.0)
    filtered = load_predictor("fast-kitti", precision="exact", align="off", scale=1.0, planes="off")
    assert isinstance(plain, TorchPredictor) and isinstance(filtered, FilteredPredictor)
    assert filtered.filter_name == "median"  # the plane stage after it: tests/inference/test_planes.py
    assert filtered.precision == "exact" and filtered.model is filtered.base.model  # forwarded
    with pytest.raises(DeepPrunerInputError, match="--filter: unknown filter 'mean'"):
        load_predictor("fast-kitti", filter="mean")
    left, right = read_pair(*(demo_asset_paths()[k] for k in ("left", "right")))
    d_plain, u_plain = plain.predict(left, right)
    d_filt, u_filt = filtered.predict(left, right)
    np.testing.assert_array_equal(u_filt, u_plain)  # the uncertainty is the network's
    want = weighted_median_filter(_t(d_plain)[None, None], _t(left).permute(2, 0, 1)[None],
                                  _t(u_plain)[None, None])[0, 0].numpy()
    np.testing.assert_array_equal(d_filt, want)


def test_the_filter_improves_the_default_model_on_the_demo_pair():
    # Measured on an EPYC (exact precision, the default best-kitti+fast-kitti): EPE 5.185 ->
    # 4.426 px, bad-2 38.11 -> 30.72 % (best-kitti alone: 6.267 -> 5.141, 47.33 -> 40.77 %); a
    # filter that stops helping (or stops being applied) fails.
    assets = demo_asset_paths()
    left, right = read_pair(assets["left"], assets["right"])
    gt, valid = read_kitti_disparity(assets["gt"])
    raw, _ = load_predictor(precision="exact", filter="none").predict(left, right)
    filt, _ = load_predictor(precision="exact").predict(left, right)
    assert epe(filt, gt, valid) < epe(raw, gt, valid) - 0.5
    assert bad_pixel(filt, gt, valid, 2.0) < bad_pixel(raw, gt, valid, 2.0) - 2.0
