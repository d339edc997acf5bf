"""The plane stage after the filter (``--planes auto``, the product default)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from deeppruner.errors import DeepPrunerInputError
from deeppruner.inference.filtering import FINAL_MEDIAN, filter_disparity
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.planes import (PlaneConfig, check_planes, fit_plane, flat_segments, noise_level,
                                         refine_with_planes)
from deeppruner.inference.predictor import FilteredPredictor, Predictor, with_filter


def _flood_labels(flat: np.ndarray) -> np.ndarray:
    """4-connected components of ``flat`` by breadth-first search, numbered in raster order."""
    h, w = flat.shape
    labels = np.full((h, w), -1)
    n = 0
    for y0 in range(h):
        for x0 in range(w):
            if not flat[y0, x0] or labels[y0, x0] >= 0:
                continue
            labels[y0, x0] = n
            todo = deque([(y0, x0)])
            while todo:
                y, x = todo.popleft()
                for v, u in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
                    if 0 <= v < h and 0 <= u < w and flat[v, u] and labels[v, u] < 0:
                        labels[v, u] = n
                        todo.append((v, u))
            n += 1
    return labels


def _two_walls(h: int = 64, w: int = 128) -> np.ndarray:
    """Two flat grey walls side by side, a textured band between them."""
    rng = np.random.default_rng(0)
    image = np.empty((h, w, 3), np.uint8)
    image[:, : w // 2 - 4] = 90
    image[:, w // 2 + 4:] = 170
    image[:, w // 2 - 4: w // 2 + 4] = rng.integers(0, 256, (h, 8, 3))
    return image


def test_flat_segments_are_the_connected_flat_regions():
    image = _two_walls()
    labels = flat_segments(image)
    assert labels.max() == 1  # two walls, numbered left first
    assert (labels[:, :20] == 0).all() and (labels[:, -20:] == 1).all()
    assert (labels[:, 62:66] == -1).all()  # the textured band joins no segment
    # on a random image with flat patches: the same partition as a breadth-first flood fill
    rng = np.random.default_rng(1)
    blocks = rng.integers(0, 4, (6, 10)) * 60
    image = np.repeat(np.repeat(blocks, 8, 0), 8, 1)[..., None].repeat(3, 2).astype(np.uint8)
    image[rng.random(image.shape[:2]) < 0.05] = 255
    labels = flat_segments(image)
    np.testing.assert_array_equal(labels, _flood_labels(labels >= 0))
    assert labels.max() > 10


def test_noise_level_reads_the_sensor_noise_not_the_shading():
    rng = np.random.default_rng(0)
    for sigma in (2.0, 5.0):  # per channel: the grey (channel mean) image has sigma / sqrt(3)
        image = np.clip(128 + rng.normal(0, sigma, (120, 160, 3)), 0, 255).astype(np.uint8)
        assert abs(noise_level(image) / (sigma / np.sqrt(3)) - 1) < 0.15
    yy, xx = np.mgrid[0:120, 0:160]
    ramp = np.repeat((40 + 1.3 * xx + 0.7 * yy)[..., None], 3, 2).astype(np.uint8)
    assert noise_level(ramp) < 1  # a lamp's linear shading is no noise (only the rounding is)


def test_a_noisy_cameras_wall_stays_one_segment():
    rng = np.random.default_rng(0)
    image = np.clip(_two_walls().astype(np.float32) + rng.normal(0, 6, (64, 128, 3)), 0, 255).astype(np.uint8)

    def largest_share(config):
        labels = flat_segments(image, config)[:, :56]
        return np.bincount(labels[labels >= 0]).max() / labels.size if (labels >= 0).any() else 0.0

    assert largest_share(PlaneConfig()) > 0.8  # measured 0.92
    assert largest_share(PlaneConfig(noise_threshold=0)) < 0.3  # 3 grey levels alone: crumbs (0.08)


def test_fit_plane_ignores_outliers():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 200, 2000), rng.uniform(0, 100, 2000)
    d = 0.05 * x - 0.1 * y + 30 + rng.normal(0, 0.2, 2000)
    d[:600] += rng.uniform(5, 40, 600)  # 30 % far off the plane
    plane, support = fit_plane(x, y, d)
    np.testing.assert_allclose(plane, [0.05, -0.1, 30], atol=0.05)
    assert 0.65 < support < 0.75


def test_fit_plane_on_collinear_points_fits_their_line():
    x = np.arange(100.0)
    plane, support = fit_plane(x, np.full(100, 7.0), 0.1 * x + 3)
    np.testing.assert_allclose(plane[0] * x + plane[1] * 7 + plane[2], 0.1 * x + 3, atol=1e-6)
    assert support == 1.0


def test_refine_replaces_planar_segments_only():
    image = _two_walls()
    h, w = image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    truth = np.where(xx < w // 2, 20 + 0.1 * xx + 0.05 * yy, 0.01 * (xx - 96) ** 2 + 0.03 * (yy - 32) ** 2 + 10)
    rng = np.random.default_rng(0)
    noisy = (truth + rng.normal(0, 0.5, (h, w))).astype(np.float32)
    outliers = rng.random((h, w)) < 0.2  # a fifth of the pixels, scattered far off
    noisy[outliers] += rng.uniform(5, 40, outliers.sum())
    refined, replaced = refine_with_planes(noisy, image)
    left = (slice(None), slice(0, w // 2 - 8))  # the blur makes the band's neighbours textured too
    assert replaced[left].all()
    assert np.abs(refined[left] - truth[left]).max() < 0.3
    # the right wall is curved: no plane holds half of it within 2 px, so it stays as it was
    right = (slice(None), slice(w // 2 + 4, None))
    assert not replaced[right].any()
    np.testing.assert_array_equal(refined[right], noisy[right])
    np.testing.assert_array_equal(refined[:, 60:68], noisy[:, 60:68])
    again = refine_with_planes(noisy, image)
    np.testing.assert_array_equal(again[0], refined)  # seeded: the same map every time


def test_a_segment_over_a_crease_keeps_both_planes():
    # one grey across a wall (upper rows) and the floor meeting it: one flat segment, two planes
    h, w = 64, 128
    image = np.full((h, w, 3), 128, np.uint8)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    truth = np.where(yy < 40, 20 + 0.02 * xx, 20 + 0.02 * xx + 0.8 * (yy - 40))
    rng = np.random.default_rng(0)
    noisy = (truth + rng.normal(0, 0.3, (h, w))).astype(np.float32)
    assert flat_segments(image).max() == 0
    refined, replaced = refine_with_planes(noisy, image)
    assert replaced.all()
    away = np.abs(yy - 40) > 3  # at the crease the two planes meet: either is right
    # (within 2 px of the crease the floor also fits the wall's plane, which tilts it slightly, and
    # the columns left of x = d + 4, out of the right image's view, do not vote: measured max 0.65,
    # mean 0.19 px; 0.50 / 0.15 with every pixel voting)
    assert np.abs(refined - truth)[away].max() < 0.8 and np.abs(refined - truth)[away].mean() < 0.25
    one, _ = refine_with_planes(noisy, image, PlaneConfig(max_planes=1))
    assert np.abs(one - truth)[away].max() > 5  # one plane would flatten the floor onto the wall


def test_pixels_whose_match_leaves_the_right_image_do_not_vote():
    # a wall at 70 px: left of x = 74 its match falls outside the right image, and there a
    # network can only guess (here 5 px too near, over 58 % of the segment)
    h, w = 64, 128
    image = np.full((h, w, 3), 128, np.uint8)
    xx = np.mgrid[0:h, 0:w][1]
    rng = np.random.default_rng(0)
    noisy = (70 + rng.normal(0, 0.3, (h, w))).astype(np.float32)
    band = xx < 74
    noisy[band] += 5
    refined, replaced = refine_with_planes(noisy, image)
    assert replaced.all()
    np.testing.assert_allclose(refined[band], 70, atol=0.3)  # the seen part's plane, carried on
    everyone, _ = refine_with_planes(noisy, image, PlaneConfig(view_margin=-1e9))
    assert np.abs(everyone[band] - 70).max() > 2  # had the guesses voted, they would have bent the plane


def test_small_segments_are_left_alone():
    image = _two_walls()
    disparity = np.random.default_rng(0).normal(30, 0.3, image.shape[:2]).astype(np.float32)
    refined, replaced = refine_with_planes(disparity, image, PlaneConfig(min_area=0.6))
    assert not replaced.any()
    np.testing.assert_array_equal(refined, disparity)


def test_plane_config_and_mode_checks():
    with pytest.raises(ValueError, match="PlaneConfig"):
        PlaneConfig(min_inliers=0)
    with pytest.raises(ValueError, match="PlaneConfig"):
        PlaneConfig(samples=2)
    with pytest.raises(ValueError, match="PlaneConfig"):
        PlaneConfig(min_in_view=1.5)
    check_planes("auto")
    check_planes("off")
    with pytest.raises(DeepPrunerInputError, match="--planes: unknown mode 'sometimes'"):
        check_planes("sometimes")
    with pytest.raises(DeepPrunerInputError, match="--planes"):
        load_predictor("fast-kitti", random_weights=True, planes="sometimes")


class _Fixed(Predictor):
    """One fixed map of the left view: a tilted plane with outliers, range width 1 px."""

    config = None

    def predict_candidates(self, left_rgb, right_rgb, seed=0):
        h, w = left_rgb.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        d = 10 + 0.05 * xx + 0.02 * yy
        d[::7, ::5] += 12
        return d[None], np.ones((1, h, w), np.float32)

    def pick_candidate(self, disparities, uncertainties):
        return disparities[0], uncertainties[0]


def test_filtered_predictor_runs_the_plane_stage_and_the_final_median_after_its_filter():
    image = _two_walls()
    base = _Fixed()
    plain = with_filter(base, "median", planes="off")
    planar = with_filter(base, "median")
    assert isinstance(planar, FilteredPredictor)
    assert (plain.filter_name, planar.filter_name) == ("median", "median+planes")
    d0, u0 = plain.predict(image, image)
    d1, u1 = planar.predict(image, image)
    planes, replaced = refine_with_planes(d0, image)
    want = filter_disparity(planes, image, None, FINAL_MEDIAN)
    np.testing.assert_array_equal(d1, want)
    assert replaced.any() and not np.array_equal(d1, d0) and not np.array_equal(want, planes)
    # a pixel the two steps moved is less certain by how far it moved
    np.testing.assert_allclose(u1, np.hypot(u0, np.abs(d1 - d0)), rtol=1e-6)
    assert (u1 >= u0).all() and (u1[replaced] > u0[replaced]).any()
    assert with_filter(base, "none") is base


def test_the_cli_refuses_an_unknown_planes_mode(capsys):
    from deeppruner.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["demo", "--planes", "sometimes"])
    assert exc.value.code == 2
    assert "--planes: invalid choice: 'sometimes'" in capsys.readouterr().err.strip().splitlines()[-1]
