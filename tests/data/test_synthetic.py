"""Tests of the synthetic stereo generator: exact ground truth, occlusion, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner.data import SceneFlow, SyntheticStereo, generate_pair, open_dataset
from deeppruner.data.synthetic import _scene, _Surface, SyntheticConfig, write_sceneflow_layout
from deeppruner.errors import DeepPrunerInputError


def _warp_right_to_left(right: np.ndarray, disp: np.ndarray) -> np.ndarray:
    h, w = disp.shape
    xr = np.arange(w)[None, :] - disp
    x0 = np.floor(xr).astype(int)
    f = (xr - x0)[..., None]
    rows = np.arange(h)[:, None]
    r = right.astype(np.float64)
    return (1 - f) * r[rows, np.clip(x0, 0, w - 1)] + f * r[rows, np.clip(x0 + 1, 0, w - 1)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ground_truth_warps_right_onto_left(seed):
    s = generate_pair(seed, size=(96, 160), photometric=False)
    assert s.left.dtype == np.uint8 and s.left.shape == (96, 160, 3)
    assert s.disparity.dtype == np.float32 and s.valid.all()
    noc = s.extra["noc"]
    assert noc.mean() > 0.5 and s.extra["occluded"].any()
    err = np.abs(_warp_right_to_left(s.right, s.disparity) - s.left).mean(axis=2)
    assert err[noc].mean() < 1.5
    assert np.median(err[noc]) < 1.0
    # the same check with a disparity off by one pixel is far worse
    off = np.abs(_warp_right_to_left(s.right, s.disparity + 1.0) - s.left).mean(axis=2)
    assert off[noc].mean() > 3 * err[noc].mean()


def test_occluded_pixels_do_not_match():
    s = generate_pair(7, size=(96, 160), photometric=False)
    occ = s.extra["occluded"]
    h, w = s.disparity.shape
    inside = occ & (np.arange(w)[None, :] - s.disparity >= 0)  # covered, not out of view
    err = np.abs(_warp_right_to_left(s.right, s.disparity) - s.left).mean(axis=2)
    assert inside.any() and err[inside].mean() > 4 * err[s.extra["noc"]].mean()


def test_right_view_solution_is_exact():
    rng = np.random.default_rng(3)
    cfg = SyntheticConfig(height=64, width=128, curved_fraction=1.0, photo_textures=False)
    surfaces = _scene(rng, cfg)
    curved = [s for s in surfaces if isinstance(s, _Surface) and s.bump is not None]
    assert curved
    xr = rng.uniform(-20, 140, 500)
    y = rng.integers(0, 64, 500).astype(np.float64)
    for s in surfaces:
        x = s.source_x(xr, y)
        np.testing.assert_allclose(x - s.disparity(x, y), xr, atol=1e-6)


def test_determinism_and_photometric_switch():
    a = generate_pair(11, size=(48, 64))
    b = generate_pair(11, size=(48, 64))
    c = generate_pair(12, size=(48, 64))
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert np.array_equal(a.disparity, b.disparity)
    assert not np.array_equal(a.left, c.left)
    plain = generate_pair(11, size=(48, 64), photometric=False)
    assert np.array_equal(plain.disparity, a.disparity)  # geometry unchanged
    assert not np.array_equal(plain.right, a.right)
    ds = SyntheticStereo(3, (40, 56), seed=5)
    assert len(ds) == 3 and np.array_equal(ds[2].left, SyntheticStereo(3, (40, 56), 5)[2].left)


def test_sizes_max_disp_and_procedural_only():
    s = generate_pair(0, size=(33, 75), max_disp=20.0, photo_textures=False)
    assert s.left.shape == (33, 75, 3)
    assert 0.5 <= s.disparity.min() and s.disparity.max() <= 20.0 + 1e-4
    with pytest.raises(DeepPrunerInputError):
        generate_pair(0, size=(4, 4))


def test_sceneflow_layout_round_trip(tmp_path):
    write_sceneflow_layout(tmp_path, 3, (40, 64), seed=2)
    ds = SceneFlow(tmp_path)
    assert len(ds) == 3 and len(SceneFlow(tmp_path, "train")) == 3
    src = SyntheticStereo(3, (40, 64), seed=2)
    for i in range(3):
        a, b = ds[i], src[i]
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert a.disparity.tobytes() == b.disparity.tobytes()
        assert np.array_equal(a.extra["noc"], b.extra["noc"])
    assert len(open_dataset("synthetic", tmp_path)) == 3
    assert len(open_dataset("synthetic", None, count=2, size=(32, 48))) == 2
