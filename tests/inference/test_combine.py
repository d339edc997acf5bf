"""Combined predictors (deeppruner.inference.combine) and the default model spec."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deeppruner import DeepPrunerInputError
from deeppruner.cli import main
from deeppruner.evaluation.metrics import bad_pixel, epe
from deeppruner.inference.alignment import AlignedPredictor
from deeppruner.inference.combine import CombinedPredictor, combine_by_uncertainty, split_model_spec
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.loading import default_model_spec, load_predictor, model_label
from deeppruner.inference.pairs import read_pair
from deeppruner.inference.predictor import FilteredPredictor, Predictor, TorchPredictor
from deeppruner.inference.scaling import AutoScaledPredictor
from deeppruner.io import read_kitti_disparity
from deeppruner.network.config import DEFAULT_MODEL, DEFAULT_PRESET


class _Constant(Predictor):
    """Returns fixed maps and records the seeds it was called with."""

    def __init__(self, disparity: np.ndarray, uncertainty: np.ndarray, max_disp: float,
                 limit: tuple[int, int] | None = None, name: str = "c") -> None:
        self.d, self.u, self.limit, self.name = disparity, uncertainty, limit, name
        self.config = type("Cfg", (), {"max_disp": max_disp})()
        self.weights_source = f"{name}.pt"
        self.seeds: list[int] = []

    def predict(self, left_rgb, right_rgb, seed=0):
        self.seeds.append(seed)
        return self.d, self.u

    def max_image_size(self):
        return self.limit

    def check_image_size(self, name, height, width):
        if self.limit is not None and (height > self.limit[0] or width > self.limit[1]):
            raise DeepPrunerInputError(f"{name}: too large for {self.name}")


def test_combine_takes_each_pixel_from_the_least_uncertain_and_the_first_on_ties():
    d1, d2 = np.full((2, 3), 1.0, np.float32), np.full((2, 3), 2.0, np.float32)
    u1 = np.array([[1, 5, 3], [0, 2, 9]], np.float32)
    u2 = np.array([[2, 4, 3], [1, 1, 8]], np.float32)
    d, u = combine_by_uncertainty([d1, d2], [u1, u2])
    np.testing.assert_array_equal(d, [[1, 2, 1], [1, 2, 2]])  # [0, 2] is a tie: the first
    np.testing.assert_array_equal(u, np.minimum(u1, u2))
    assert d.dtype == np.float32 and u.dtype == np.float32
    with pytest.raises(ValueError, match="same number"):
        combine_by_uncertainty([d1, d2], [u1])


def test_split_model_spec(tmp_path):
    odd = tmp_path / "run+1.pt"
    odd.write_bytes(b"")
    assert split_model_spec(str(odd)) == [str(odd)]  # a file named with a '+' is one model
    assert split_model_spec(None) == [None]
    assert split_model_spec("best-kitti") == ["best-kitti"]
    assert split_model_spec("best-kitti+fast-kitti") == ["best-kitti", "fast-kitti"]
    assert split_model_spec(DEFAULT_MODEL) == [DEFAULT_PRESET, "fast-kitti"]
    with pytest.raises(DeepPrunerInputError, match="empty model name"):
        split_model_spec("best-kitti+")


def test_combined_predictor_runs_every_part_with_the_same_seed_and_joins_their_limits():
    a = _Constant(np.zeros((2, 2), np.float32), np.ones((2, 2), np.float32), 192, (400, 600), "a")
    b = _Constant(np.ones((2, 2), np.float32), np.array([[0, 2], [2, 0]], np.float32), 96, (500, 500), "b")
    c = CombinedPredictor([b, a])
    d, u = c.predict(None, None, seed=7)
    np.testing.assert_array_equal(d, [[1, 0], [0, 1]])
    assert a.seeds == [7] and b.seeds == [7]
    assert c.config.max_disp == 192  # the widest range decides the colour scale and memory check
    assert c.max_image_size() == (400, 500)
    assert c.name == "b+a" and c.weights_source == "b.pt+a.pt"
    with pytest.raises(DeepPrunerInputError, match="too large for b"):
        c.check_image_size("x.png", 450, 520)
    with pytest.raises(ValueError, match="at least two"):
        CombinedPredictor([a])


def test_filter_joint_filters_every_part_of_a_combination_together():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    maps = [rng.uniform(0, 40, (20, 30)).astype(np.float32) for _ in range(2)]
    uncs = [rng.uniform(0, 10, (20, 30)).astype(np.float32) for _ in range(2)]
    a, b = _Constant(maps[0], uncs[0], 192, name="a"), _Constant(maps[1], uncs[1], 96, name="b")
    combined = CombinedPredictor([a, b])
    cands, cand_u = combined.predict_candidates(left, left, seed=2)
    np.testing.assert_array_equal(cands, np.stack(maps))
    np.testing.assert_array_equal(cand_u, np.stack(uncs))
    from deeppruner.inference.filtering import filter_disparity

    d, u = FilteredPredictor(combined, joint=True).predict(left, left, seed=2)
    np.testing.assert_array_equal(d, filter_disparity(np.stack(maps), left, np.stack(uncs)))
    np.testing.assert_array_equal(u, np.minimum(*uncs))
    # --filter median (the default) filters the per-pixel pick instead.
    pick_d, pick_u = combine_by_uncertainty(maps, uncs)
    d_pick, u_pick = FilteredPredictor(combined).predict(left, left, seed=2)
    np.testing.assert_array_equal(d_pick, filter_disparity(pick_d, left, pick_u))
    np.testing.assert_array_equal(u_pick, u)
    assert not np.array_equal(d, d_pick)
    # The maps of one run, filtered afterwards, give what predict gives (and the pick is predict's).
    for joint, want in ((True, (d, u)), (False, (d_pick, u_pick))):
        got = FilteredPredictor(combined, joint=joint).filter_candidates(left, cands, cand_u)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(combined.pick_candidate(cands, cand_u)[0], pick_d)
    np.testing.assert_array_equal(a.pick_candidate(cands[:1], cand_u[:1])[0], maps[0])
    # One network: both filters see its single map.
    for joint in (False, True):
        d1, u1 = FilteredPredictor(a, joint=joint).predict(left, left)
        np.testing.assert_array_equal(d1, filter_disparity(maps[0], left, uncs[0]))
        np.testing.assert_array_equal(u1, uncs[0])
    from deeppruner.inference.predictor import with_filter

    assert with_filter(combined, "joint").joint and not with_filter(combined, "median").joint
    assert with_filter(combined, "none") is combined
    # Each part's filter_weight scales its candidates in the joint filter (not in the pick's).
    a.filter_weight = 0.3
    assert combined.candidate_weights() == (0.3, 1.0)
    d_w, _ = FilteredPredictor(combined, joint=True).predict(left, left, seed=2)
    np.testing.assert_array_equal(d_w, filter_disparity(np.stack(maps), left, np.stack(uncs), map_weights=(0.3, 1.0)))
    assert not np.array_equal(d_w, d)
    np.testing.assert_array_equal(FilteredPredictor(combined).predict(left, left, seed=2)[0], d_pick)


def test_the_embedded_best_weighs_less_in_the_joint_filter_and_only_the_embedded_file(tmp_path):
    import math
    import shutil

    from deeppruner.inference.combine import EMBEDDED_FILTER_WEIGHTS
    from deeppruner.network.model import default_weights_path, weights_sha256

    # The weight was chosen for this file (benchmarks/NOTES_train.md): a new embedded Best needs
    # it measured again, and this checksum updated with it.
    path = default_weights_path("best-kitti")
    assert weights_sha256("best-kitti") == "cef02d504ada58fe13f530bcc2e9ef818a6ac7fe81c5da866d4cb91c3313ce57"
    assert EMBEDDED_FILTER_WEIGHTS["best-kitti"] == pytest.approx(math.exp(-0.5))
    default = load_predictor(precision="exact", filter="joint")
    assert default.base.candidate_weights() == (pytest.approx(math.exp(-0.5)), 1.0)
    copy = tmp_path / "my_best.pt"
    shutil.copy(path, copy)
    mine = load_predictor(f"{copy}+fast-kitti", precision="exact", filter="joint")
    assert mine.base.candidate_weights() == (1.0, 1.0)
    assert load_predictor("best-kitti", random_weights=True, filter="none").filter_weight == 1.0


def test_default_model_spec_keeps_the_single_model_options():
    assert default_model_spec(None) == DEFAULT_MODEL
    assert default_model_spec(None, preset="fast-kitti") is None
    assert default_model_spec(None, random_weights=True) is None
    assert default_model_spec(None, backend="onnxruntime") is None
    assert default_model_spec("fast-kitti") == "fast-kitti"
    assert model_label(None) == DEFAULT_MODEL
    assert model_label(None, preset="fast-kitti") == "fast-kitti"
    assert model_label("fast-kitti") == "fast-kitti"


def test_load_predictor_default_is_the_filtered_combination_of_both_embedded_networks():
    default = load_predictor(precision="exact")
    assert isinstance(default, AlignedPredictor)  # --vertical-align auto, around the rest
    assert isinstance(default.inner, AutoScaledPredictor)  # --scale auto, around the filter
    default = default.inner.inner
    assert isinstance(default, FilteredPredictor) and isinstance(default.base, CombinedPredictor)
    assert [p.config.variant for p in default.base.parts] == ["best", "fast"]
    assert all(isinstance(p, TorchPredictor) for p in default.base.parts)
    single = load_predictor(preset="fast-kitti", precision="exact", filter="none", align="off", scale=1.0)
    assert isinstance(single, TorchPredictor)
    with pytest.raises(DeepPrunerInputError, match="takes no --preset or --onnx"):
        load_predictor("best-kitti+fast-kitti", preset="best-kitti")
    with pytest.raises(DeepPrunerInputError, match="nope: no such checkpoint"):
        load_predictor("fast-kitti+nope")


def test_combination_equals_combining_the_parts_and_beats_best_alone_on_the_demo_pair():
    # Measured on an EPYC (exact precision, the weights embedded on 2026-12-25, filtered), seed 0
    # / seed 3 (this test's): best-kitti EPE 4.757 / 4.711 px, bad-2 39.38 / 39.26 %;
    # best-kitti+fast-kitti, the pick filtered (--filter median) 4.353 / 4.343 px, 29.90 / 29.97 %;
    # both maps filtered jointly with Best's candidates weighted exp(-0.5) (--filter joint) 4.387
    # / 4.386 px, 29.18 / 28.69 %. Best gives 36.9 % of the pick's pixels.  (With the files
    # before, Best alone was 0.66 px worse than the pick, now 0.37: the Best of 2026-12-25 is the
    # better one on this pair.)
    assets = demo_asset_paths()
    left, right = read_pair(assets["left"], assets["right"])
    gt, valid = read_kitti_disparity(assets["gt"])
    best = load_predictor("best-kitti", precision="exact", filter="none")
    fast = load_predictor("fast-kitti", precision="exact", filter="none")
    both = load_predictor("best-kitti+fast-kitti", precision="exact", filter="none")
    outputs = [p.predict(left, right, seed=3) for p in (best, fast)]
    d, u = both.predict(left, right, seed=3)
    want_d, want_u = combine_by_uncertainty([o[0] for o in outputs], [o[1] for o in outputs])
    np.testing.assert_array_equal(d, want_d)
    np.testing.assert_array_equal(u, want_u)
    assert 0.2 < np.mean(want_d == outputs[0][0]) < 0.8  # both networks contribute
    from deeppruner.inference.filtering import filter_disparity

    best_f = filter_disparity(outputs[0][0], left, outputs[0][1])
    both_f = filter_disparity(d, left, u)
    assert epe(both_f, gt, valid) < epe(best_f, gt, valid) - 0.25
    assert bad_pixel(both_f, gt, valid, 2.0) < bad_pixel(best_f, gt, valid, 2.0) - 4.0
    joint_f = filter_disparity(np.stack([o[0] for o in outputs]), left, np.stack([o[1] for o in outputs]),
                               map_weights=both.candidate_weights())
    assert bad_pixel(joint_f, gt, valid, 2.0) < bad_pixel(best_f, gt, valid, 2.0) - 4.0
    assert np.mean(joint_f != both_f) > 0.01  # --filter joint is a different map


def test_cli_refuses_combinations_where_one_network_is_needed(tmp_path, capsys):
    rc = main(["export", "--model", "best-kitti+fast-kitti", "-o", str(tmp_path / "m.onnx")])
    assert rc == 2 and "export writes one network" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()
    rc = main(["demo", "--model", "best-kitti+mine.pt", "-o", str(tmp_path / "d")])
    assert rc == 2 and "'mine.pt' is not a preset" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_evaluate_reports_the_combined_spec(tmp_path):
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--dataset", "synthetic", "--count", "1", "--size", "256", "256",
               "--model", "fast-kitti+fast-kitti", "--filter", "none", "--quiet", "--json", str(out)])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["model"]["spec"] == "fast-kitti+fast-kitti"
    assert report["model"]["filter"] == "none"


def test_evaluate_filter_joint_reaches_the_predictor(tmp_path):
    from deeppruner.data import SyntheticStereo

    out = tmp_path / "r.json"
    spec = "fast-kitti+fast-kitti"
    assert main(["evaluate", "--dataset", "synthetic", "--count", "1", "--size", "256", "256",
                 "--model", spec, "--filter", "joint", "--quiet", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["model"]["filter"] == "joint+planes"  # --planes auto follows every filter
    sample = SyntheticStereo(1, (256, 256), seed=0, version=1)[0]
    joint = load_predictor(spec, filter="joint")
    assert isinstance(joint.inner.inner, FilteredPredictor) and joint.joint
    want = epe(joint.predict(sample.left, sample.right, seed=0)[0], sample.disparity, sample.valid)
    assert report["mean"]["epe_all"] == pytest.approx(want, rel=1e-5)
