"""Semi-global matching (deeppruner.classical.sgm) and its use as the fusion's fourth candidate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner.classical.sgm import SGMConfig, _aggregate, _census_words, census_cost, luma, semi_global_matching
from deeppruner.inference.fusing import SGM_MAX_WIDTH, sgm_candidate, with_sgm_candidate


def _textured_pair(disparity: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random-texture left image and the right view of a scene whose left-view disparity
    (integer px) is ``disparity``: right(x - d) = left(x), nearer surfaces drawn last."""
    rng = np.random.default_rng(seed)
    h, w = disparity.shape
    # blurred noise: texture SGM can match, smooth enough for a sub-pixel parabola
    noise = rng.uniform(0, 255, (h, w + 64, 3))
    kernel = np.ones(3) / 3
    for axis in (0, 1):
        noise = np.apply_along_axis(lambda v: np.convolve(v, kernel, mode="same"), axis, noise)
    left = noise[:, :w].astype(np.uint8)
    right = np.zeros_like(left)
    drawn = np.full((h, w), -1)
    for y in range(h):
        for x in np.argsort(disparity[y], kind="stable"):  # far first, near last
            xr = x - int(disparity[y, x])
            if 0 <= xr < w and disparity[y, x] >= drawn[y, xr]:
                right[y, xr], drawn[y, xr] = left[y, x], disparity[y, x]
    # right pixels nothing maps to (uncovered background) get fresh texture
    hole = drawn < 0
    right[hole] = noise[:, w:w + 1].repeat(w, 1)[hole].astype(np.uint8)
    return left, right


def test_census_cost_counts_the_differing_census_bits_and_sums_them_over_the_box():
    rng = np.random.default_rng(5)
    gl = torch.from_numpy(rng.uniform(0, 255, (9, 12)).astype(np.float32))
    gr = torch.from_numpy(rng.uniform(0, 255, (9, 12)).astype(np.float32))
    wl, wr = _census_words(gl, 5), _census_words(gr, 5)
    single = census_cost(gl, gr, SGMConfig(max_disparity=4, window=1))[0]
    assert single.dtype == torch.uint8
    for y, d, x in [(0, 0, 0), (4, 1, 7), (8, 3, 11), (2, 2, 5)]:
        assert single[y, d, x] == bin(int(wl[y, x]) ^ int(wr[y, x - d])).count("1")
    boxed = census_cost(gl, gr, SGMConfig(max_disparity=4, window=3))[0]
    padded = np.pad(single.numpy().astype(np.int64), ((1, 1), (0, 0), (1, 1)), mode="edge")
    want = sum(padded[dy:dy + 9, :, dx:dx + 12] for dy in range(3) for dx in range(3))
    np.testing.assert_array_equal(boxed.numpy(), want)
    # sums that do not fit a byte (24 bits x 25 pixels) are kept in int16
    wide = census_cost(gl, gr, SGMConfig(max_disparity=4, window=5))[0]
    assert wide.dtype == torch.int16 and wide.max() > 255


def test_the_ternary_census_ignores_noise_below_its_tolerance():
    rng = np.random.default_rng(9)
    flat = torch.from_numpy((100 + rng.integers(-1, 2, (12, 20))).astype(np.float32))  # +-1 noise
    assert _census_words(flat, 5).any()  # the binary census turns the noise into bits
    ternary = _census_words(flat, 5, tolerance=2.0)
    assert ternary.dtype == np.uint64 and not ternary.any()
    # an edge brighter by more than the tolerance sets the upper 24 bits of the pixels beside it
    edge = flat.clone()
    edge[:, 10:] += 50
    words = _census_words(edge, 5, tolerance=2.0)
    assert words[6, 9] >> 24 != 0 and words[6, 9] & (2 ** 24 - 1) == 0
    assert words[6, 10] & (2 ** 24 - 1) != 0 and words[6, 10] >> 24 == 0
    for y, x in [(3, 4), (6, 9), (6, 10), (11, 19)]:
        want = sum(((edge[min(max(y + dy, 0), 11), min(max(x + dx, 0), 19)] < edge[y, x] - 2) << k)
                   + ((edge[min(max(y + dy, 0), 11), min(max(x + dx, 0), 19)] > edge[y, x] + 2) << (k + 24))
                   for k, (dy, dx) in enumerate((dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                                                if (dy, dx) != (0, 0)))
        assert int(words[y, x]) == int(want)
    config = SGMConfig(max_disparity=8, census_tolerance=2.0)
    rows, columns = census_cost(edge, edge, config)
    assert rows.dtype == torch.int16 and rows.max() <= 48 * 9  # 48 bits a pixel, 3 x 3 box
    torch.testing.assert_close(columns, rows.permute(2, 1, 0), rtol=0, atol=0)


def test_sgm_with_the_ternary_census_recovers_a_shift():
    disparity = np.full((48, 96), 7)
    disparity[12:36, 30:60] = 13
    left, right = _textured_pair(disparity, seed=10)
    d, diff = semi_global_matching(left, right, SGMConfig(max_disparity=32, census_tolerance=2.0))
    assert np.mean(np.abs(d[4:-4, 20:-4] - disparity[4:-4, 20:-4]) < 0.5) > 0.9
    assert np.mean(diff[16:32, 36:56] < 0.5) > 0.95


def _reference_aggregate(cost: np.ndarray, grey: np.ndarray, config: SGMConfig) -> np.ndarray:
    """The eight path recursions pixel by pixel, straight from their definition (integer costs,
    P1 and P2 in box-sum units): the check on the vectorised scans."""
    h, d_count, w = cost.shape
    scale = config.window ** 2
    p1 = round(config.p1 * scale)
    total = np.zeros(cost.shape, np.int64)
    for ry, rx in [(0, 1), (0, -1), (1, -1), (1, 0), (1, 1), (-1, -1), (-1, 0), (-1, 1)]:
        path = np.zeros(cost.shape, np.int64)
        for y in (range(h) if ry >= 0 else range(h - 1, -1, -1)):
            for x in (range(w) if rx >= 0 else range(w - 1, -1, -1)):
                py, px = y - ry, x - rx
                if not (0 <= py < h and 0 <= px < w):
                    path[y, :, x] = cost[y, :, x]
                    continue
                before = path[py, :, px]
                p2 = config.p2 * scale / (1 + abs(float(grey[y, x]) - float(grey[py, px])) / config.p2_gradient)
                p2 = max(round(p2), p1)
                for d in range(d_count):
                    options = [before[d], before.min() + p2]
                    options += [before[k] + p1 for k in (d - 1, d + 1) if 0 <= k < d_count]
                    path[y, d, x] = cost[y, d, x] + min(options) - before.min()
        total += path
    return total


def test_the_scans_follow_the_path_recursion_exactly():
    disparity = np.full((10, 14), 2)
    disparity[3:7, 5:10] = 4
    left, right = _textured_pair(disparity, seed=6)
    config = SGMConfig(max_disparity=6)
    gl, gr = luma(left), luma(right)
    want = _reference_aggregate(census_cost(gl, gr, config)[0].numpy().astype(np.int64), gl.numpy(), config)
    for workers in (1, 3):  # paths on threads, adding into the same sums
        with torch.inference_mode():
            total, left_winners, right_winners = _aggregate(gl, gr, config, workers)
        assert total.dtype == torch.int16
        np.testing.assert_array_equal(total.numpy(), want)
        # the winners taken plane by plane, in worker shares, are argmin's (the first of equal costs)
        np.testing.assert_array_equal(left_winners.numpy(), want.argmin(1))
        h, d_count, w = want.shape
        along = np.full((h, d_count, w), np.iinfo(np.int64).max)  # right pixel x reads left x + d
        for d in range(d_count):
            along[:, d, :w - d] = want[:, d, d:]
        np.testing.assert_array_equal(right_winners.numpy(), along.argmin(1))


def test_the_maps_do_not_depend_on_the_number_of_workers():
    disparity = np.full((37, 70), 3)
    disparity[10:30, 20:45] = 11
    left, right = _textured_pair(disparity, seed=7)
    config = SGMConfig(max_disparity=24)
    d1, u1 = semi_global_matching(left, right, config, workers=1)
    for workers in (2, 5):
        d, u = semi_global_matching(left, right, config, workers=workers)
        np.testing.assert_array_equal(d, d1)
        np.testing.assert_array_equal(u, u1)
    threads = torch.get_num_threads()
    semi_global_matching(left, right, config)
    assert torch.get_num_threads() == threads  # restored
    with pytest.raises(ValueError, match="workers"):
        semi_global_matching(left, right, config, workers=0)


@pytest.mark.parametrize("shape", [(1, 1, 3), (1, 40), (40, 1, 3), (6, 9, 3)])
def test_images_narrower_than_the_disparity_range_or_one_pixel_thin_work(shape):
    rng = np.random.default_rng(8)
    left, right = (rng.integers(0, 256, shape).astype(np.uint8) for _ in range(2))
    d, diff = semi_global_matching(left, right, SGMConfig(max_disparity=16), workers=2)
    assert d.shape == diff.shape == shape[:2]
    assert np.isfinite(d).all() and (d >= 0).all() and (d <= 15).all()
    assert (diff[:, 0] <= 16).all() and np.isfinite(diff).all()


def test_census_cost_is_zero_at_the_true_shift_and_both_layouts_agree():
    disparity = np.full((40, 64), 6)
    left, right = _textured_pair(disparity)
    config = SGMConfig(max_disparity=16, window=1)
    gl = torch.from_numpy(left[..., 0]).float()
    gr = torch.from_numpy(right[..., 0]).float()
    cost = census_cost(gl, gr, config)[0]
    assert cost.shape == (40, 16, 64)
    # away from the borders the census windows of matching pixels are identical
    assert cost[3:-3, 6, 6 + 3:-3].max() == 0
    assert cost[3:-3, 3, 6 + 3:-3].float().mean() > 5
    # where x - d leaves the right image the cost is the largest a 5x5 census gives
    assert (cost[:, 10, :10] == 24).all()
    for window in (1, 3):
        config = SGMConfig(max_disparity=16, window=window)
        rows, columns = census_cost(gl, gr, config)
        torch.testing.assert_close(columns, rows.permute(2, 1, 0), rtol=0, atol=0)


def test_sgm_recovers_a_fronto_parallel_shift_to_a_fraction_of_a_pixel():
    disparity = np.full((48, 96), 9)
    left, right = _textured_pair(disparity, seed=1)
    d, diff = semi_global_matching(left, right, SGMConfig(max_disparity=32))
    assert d.shape == diff.shape == (48, 96) and d.dtype == diff.dtype == np.float32
    inner = np.s_[4:-4, 9 + 4:-4]
    assert np.mean(np.abs(d[inner] - 9) < 0.5) > 0.97
    assert np.mean(diff[inner] < 0.5) > 0.97  # sub-pixel left winners against integer right ones
    # the first 9 columns have no match in the right image; the check fails most of them (the
    # first two can pass it with the only disparities they have, 0 and 1)
    assert np.mean(diff[:, 3:9] > 1) > 0.9


def test_occlusions_fail_the_check_and_are_filled_from_the_background():
    disparity = np.full((64, 128), 4)
    disparity[16:48, 60:90] = 16  # a nearer square
    left, right = _textured_pair(disparity, seed=2)
    d, diff = semi_global_matching(left, right, SGMConfig(max_disparity=32))
    # left of the square the background is hidden in the right view (12 px: 16 - 4)
    occluded = np.s_[20:44, 50:58]
    assert np.mean(diff[occluded] > 1) > 0.7
    assert np.mean(np.abs(d[occluded] - 4) < 1) > 0.8  # filled with the farther surface
    assert np.mean(np.abs(d[22:42, 66:86] - 16) < 0.5) > 0.95
    assert np.mean(np.abs(d[20:44, 100:124] - 4) < 0.5) > 0.95


def test_sgm_config_and_inputs_are_checked():
    for bad in ({"max_disparity": 1}, {"census": 4}, {"window": 2}, {"window": 37}, {"window": 27, "census_tolerance": 2},
                {"p1": 5, "p2": 1}, {"census_tolerance": -1}, {"p2_gradient": -1}):
        with pytest.raises(ValueError, match="SGMConfig"):
            SGMConfig(**bad)
    with pytest.raises(ValueError, match="different shapes"):
        semi_global_matching(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9, 3), np.uint8))
    with pytest.raises(ValueError, match="up to 5 x 5"):
        census_cost(torch.zeros(8, 8), torch.zeros(8, 8), SGMConfig(census=7))


def test_the_fusion_candidate_caps_the_check_and_is_appended_only_for_four_candidates():
    left, _ = _textured_pair(np.full((32, 256), 5), seed=3)
    right, _ = _textured_pair(np.full((32, 256), 5), seed=4)  # unrelated: the check fails widely
    d, u = sgm_candidate(left, right)
    # the candidate: 192 disparities, the ternary census (tolerance 2)
    want_d, diff = semi_global_matching(left, right, SGMConfig(max_disparity=192, census_tolerance=2.0))
    np.testing.assert_array_equal(d, want_d)
    np.testing.assert_array_equal(u, np.minimum(diff, SGM_MAX_WIDTH))
    assert diff.max() > SGM_MAX_WIDTH  # the cap is used
    maps, widths = np.zeros((3, 32, 256), np.float32), np.ones((3, 32, 256), np.float32)
    same = with_sgm_candidate(3, maps, widths, left, right)
    assert same[0] is maps and same[1] is widths
    four = with_sgm_candidate(4, maps, widths, left, right)
    np.testing.assert_array_equal(four[0][3], d)
    np.testing.assert_array_equal(four[1][3], u)
    given = with_sgm_candidate(4, maps, widths, left, right, sgm=(d + 1, u))
    np.testing.assert_array_equal(given[0][3], d + 1)
    with pytest.raises(ValueError, match="cannot take"):
        with_sgm_candidate(5, maps, widths, left, right)
