"""``--filter fusion``: the learned fusion after the median filter (deeppruner.inference.fusing)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner import DeepPrunerInputError
from deeppruner.cli import main
from deeppruner.evaluation.metrics import bad_pixel, epe, sparsification
from deeppruner.inference.combine import CombinedPredictor
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.filtering import filter_disparity
from deeppruner.inference.fusing import (candidate_spread, check_fusion_parts, fuse_maps, fused_uncertainty,
                                        sgm_candidate)
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.pairs import read_pair
from deeppruner.inference.predictor import FilteredPredictor
from deeppruner.io import read_kitti_disparity
from deeppruner.network.fusion import FusionConfig, FusionNet, embedded_fusion_path, load_fusion, save_fusion


def test_fusion_is_refused_for_every_model_but_the_embedded_pair(tmp_path, capsys):
    check_fusion_parts(["best-kitti", "fast-kitti"])
    for parts in (["best-kitti"], ["fast-kitti", "best-kitti"], ["best-kitti", "mine.pt"]):
        with pytest.raises(DeepPrunerInputError, match="--filter fusion: its weights were trained"):
            check_fusion_parts(parts)
    with pytest.raises(DeepPrunerInputError, match="--random-weights"):
        check_fusion_parts(["best-kitti", "fast-kitti"], random_weights=True)
    with pytest.raises(DeepPrunerInputError, match="--filter fusion"):
        load_predictor("best-kitti", filter="fusion")
    out = tmp_path / "d"
    assert main(["demo", "--model", "fast-kitti", "--filter", "fusion", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--filter fusion" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_fusion_files_round_trip_and_bad_files_get_one_line(tmp_path):
    net = FusionNet(FusionConfig(channels=4, dilations=(1, 2)))
    path = tmp_path / "f.pt"
    save_fusion(net, path)
    back = load_fusion(path)
    assert back.config == net.config and not back.training
    for a, b in zip(net.state_dict().values(), back.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(DeepPrunerInputError, match="no such fusion weights file"):
        load_fusion(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(DeepPrunerInputError, match="junk.pt: not a fusion weights file"):
        load_fusion(junk)
    torch.save({"state_dict": net.state_dict()}, junk)  # no config
    with pytest.raises(DeepPrunerInputError, match="not a fusion weights file"):
        load_fusion(junk)


def test_the_embedded_fusion_loads_and_fuse_maps_matches_the_module():
    assert embedded_fusion_path().is_file()
    net = load_fusion()
    # the embedded shape: blocks at half resolution (2026-12-23), the SGM map a fourth candidate and
    # 5x5 patch correlations as inputs (2026-12-24)
    assert net.config == FusionConfig(candidates=4, scale=2, ncc_window=5)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)
    right = np.roll(left, -4, axis=1)
    d = np.stack([np.full((64, 96), v, np.float32) for v in (4.0, 5.0, 3.0, 4.5)])
    u = np.ones_like(d)
    got = fuse_maps(net, left, right, d, u)
    with torch.no_grad():
        want = net(torch.from_numpy(left).permute(2, 0, 1)[None], torch.from_numpy(right).permute(2, 0, 1)[None],
                   torch.from_numpy(d)[None], torch.from_numpy(u)[None])[0, 0].numpy()
    assert got.shape == (64, 96) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    assert np.all(got >= 3.0 - 2.0) and np.all(got <= 5.0 + 2.0)  # within the candidates and the bound


def test_bf16_fusion_stays_within_a_small_distance_of_float32():
    """``--precision bf16`` runs the fusion's convolutions in bfloat16; the blend stays float32.
    Measured on these inputs: mean |bf16 - fp32| 0.002-0.003 px, max 0.28 px, error against the
    truth equal to within 0.0001 px."""
    from deeppruner.data import open_dataset

    net = load_fusion()
    sample = open_dataset("synthetic", count=1, size=(128, 256), seed=11).load(0)
    gt = np.nan_to_num(sample.disparity.astype(np.float32))
    rng = np.random.default_rng(0)
    # candidates as the fusion meets them: near the truth, off by a few px, shifted across edges, noisy
    cands = np.stack([gt + rng.normal(0, 0.5, gt.shape), gt + 3.0, np.roll(gt, 5, 1),
                      gt + rng.normal(0, 4, gt.shape)]).astype(np.float32)
    widths = np.abs(rng.normal(0, 2, cands.shape)).astype(np.float32)
    fp32 = fuse_maps(net, sample.left, sample.right, cands, widths)
    bf16 = fuse_maps(net, sample.left, sample.right, cands, widths, bf16=True)
    diff = np.abs(bf16 - fp32)
    assert 0 < diff.max() < 2.0 and diff.mean() < 0.02, (diff.mean(), diff.max())  # > 0: bf16 did run
    valid = sample.valid
    assert abs(np.abs(bf16 - gt)[valid].mean() - np.abs(fp32 - gt)[valid].mean()) < 0.02


def test_candidate_spread_is_max_minus_min_over_the_fused_map_and_the_candidates():
    candidates = np.array([[[1.0, 5.0]], [[2.0, 5.0]]], np.float32)
    spread = candidate_spread(np.array([[0.5, 9.0]], np.float32), candidates)
    np.testing.assert_array_equal(spread, [[1.5, 4.0]])
    assert spread.dtype == np.float32


def test_fused_uncertainty_is_the_range_width_where_all_agree_and_grows_with_disagreement():
    width = np.array([[1.0, 2.0, 3.0]], np.float32)
    agree = np.full((3, 1, 3), 10.0, np.float32)
    np.testing.assert_array_equal(fused_uncertainty(np.full((1, 3), 10.0, np.float32), agree, width), width)
    apart = agree.copy()
    apart[1] += np.array([[0.0, 4.0, 0.0]])  # one network 4 px off at the middle pixel only
    apart[2] -= np.array([[0.0, 0.0, 4.0]])  # and another 4 px the other way at the last
    u = fused_uncertainty(np.full((1, 3), 10.0, np.float32), apart, width)
    np.testing.assert_allclose(u, [[1.0, np.hypot(2.0, 4.0), np.hypot(3.0, 4.0)]], rtol=1e-6)
    assert u.dtype == np.float32
    # the fused map's own distance from the candidates counts too
    u_off = fused_uncertainty(np.full((1, 3), 13.0, np.float32), agree, width)
    np.testing.assert_allclose(u_off, np.hypot(width, 3.0), rtol=1e-6)


def test_fusion_runs_after_the_median_of_the_pick_and_improves_the_demo_pair():
    assets = demo_asset_paths()
    left, right = read_pair(assets["left"], assets["right"])
    gt, valid = read_kitti_disparity(assets["gt"])
    fused = load_predictor(precision="exact", filter="fusion", align="off", scale=1.0, planes="off")
    assert isinstance(fused, FilteredPredictor) and isinstance(fused.base, CombinedPredictor)
    assert fused.fusion is not None
    maps, unc = fused.base.predict_candidates(left, right, seed=3)
    pick, pick_u = fused.base.pick_candidate(maps, unc)
    median = filter_disparity(pick, left, pick_u)
    d, u = fused.filter_candidates(left, maps, unc, right_rgb=right)
    sgm_d, sgm_u = sgm_candidate(left, right)
    want = fuse_maps(fused.fusion, left, right, np.concatenate([median[None], maps, sgm_d[None]]),
                     np.concatenate([pick_u[None], unc, sgm_u[None]]))
    np.testing.assert_array_equal(d, want)
    np.testing.assert_array_equal(u, fused_uncertainty(d, np.concatenate([median[None], maps, sgm_d[None]]), pick_u))
    # the disagreement makes the uncertainty rank the fused map's errors better than the range width
    assert sparsification(d, gt, u, valid).ause < sparsification(d, gt, pick_u, valid).ause
    with pytest.raises(ValueError, match="needs right_rgb"):
        fused.filter_candidates(left, maps, unc)
    # Measured on a 2-core AVX2 EPYC (exact kernels, benchmarks/demo_pair_scores.py), seed 0 / seed 3
    # (this test's): --filter median 4.426 / 4.369 px, bad-2 30.72 / 30.36 %; the three-candidate
    # fusion embedded before 4.347 / 4.325 px, 29.20 / 28.56 %.  The four-candidate one (with SGM):
    # `deeppruner demo` (fp32, seed 0) 4.01 px, D1 17.9 % against 4.34 px, 19.2 % before.
    assert epe(d, gt, valid) < epe(median, gt, valid) - 0.02
    assert bad_pixel(d, gt, valid, 2.0) < bad_pixel(median, gt, valid, 2.0) - 0.5


def test_the_embedded_networks_are_the_files_the_fusion_was_trained_on():
    from deeppruner.inference.fusing import FUSION_PARTS, FUSION_TRAINED_ON
    from deeppruner.network.model import default_weights_path, weights_sha256

    for preset in FUSION_PARTS:
        path = default_weights_path(preset)
        assert path is not None, preset
        assert weights_sha256(preset) == FUSION_TRAINED_ON[preset], (
            f"{path} changed: train the fusion again on the new pair (recipes/default_model.sh step 11)")


def test_a_four_candidate_fusion_gets_the_sgm_map_as_its_last_candidate():
    from deeppruner.inference.predictor import Predictor

    class TwoMaps(Predictor):
        """Two fixed maps of the left view, as a combined model's parts would give."""

        config = None

        def predict_candidates(self, left_rgb, right_rgb, seed=0):
            h, w = left_rgb.shape[:2]
            return (np.stack([np.full((h, w), 5.0, np.float32), np.full((h, w), 7.0, np.float32)]),
                    np.stack([np.ones((h, w), np.float32), np.full((h, w), 2.0, np.float32)]))

        def pick_candidate(self, disparities, uncertainties):
            return disparities[0], uncertainties[0]

    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (32, 64, 3), dtype=np.uint8)
    right = np.roll(left, -5, axis=1)
    torch.manual_seed(0)
    net = FusionNet(FusionConfig(candidates=4, channels=4, dilations=(1,))).eval()
    with torch.no_grad():
        net.head.weight.normal_(0, 0.1)  # not the near-identity start: every input matters
    base = TwoMaps()
    filtered = FilteredPredictor(base, fusion=net)
    d, u = filtered.predict(left, right)
    maps, widths = base.predict_candidates(left, right)
    median = filter_disparity(maps[0], left, widths[0])
    sgm_d, sgm_u = sgm_candidate(left, right)
    want = fuse_maps(net, left, right, np.stack([median, maps[0], maps[1], sgm_d]),
                     np.stack([widths[0], widths[0], widths[1], sgm_u]))
    np.testing.assert_array_equal(d, want)
    # the reported uncertainty counts every candidate's disagreement, SGM's too
    np.testing.assert_array_equal(u, fused_uncertainty(d, np.stack([median, maps[0], maps[1], sgm_d]), widths[0]))
    three = FusionNet(FusionConfig(candidates=3, channels=4, dilations=(1,))).eval()
    assert not np.array_equal(FilteredPredictor(base, fusion=three).predict(left, right)[0], d)
