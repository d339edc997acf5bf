"""Tests of the evaluation library (fake predictors) and the evaluate command end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deeppruner.cli import main
from deeppruner.data import SyntheticStereo, write_sceneflow_layout
from deeppruner.errors import DeepPrunerInputError
from deeppruner.evaluation.evaluate import evaluate, summary_lines, write_report


class _Oracle:
    """Predicts the ground truth plus a known error on the left half."""

    def __init__(self, data):
        self.gt = {data[i].left.tobytes(): data[i].disparity for i in range(len(data))}

    def __call__(self, left, right):
        d = self.gt[left.tobytes()].copy()
        err = np.zeros_like(d)
        err[:, : d.shape[1] // 2] = 5.0
        return d + err, err  # uncertainty equals the true error


def test_evaluate_library(tmp_path):
    data = SyntheticStereo(2, (32, 48), seed=1)
    report = evaluate(_Oracle(data), data, progress=False, error_map_dir=tmp_path / "maps")
    assert report["count"] == 2 and len(report["per_image"]) == 2
    assert report["mean"]["epe_all"] == pytest.approx(2.5)
    assert report["pooled"]["bad4_all"] == pytest.approx(50.0)
    assert report["mean"]["epe_noc"] > 0
    sp = report["sparsification"]["epe"]
    assert sp["ause"] == pytest.approx(0.0, abs=1e-6)  # perfect uncertainty
    # keeping 80 %: 30 % at error 5 and 50 % at 0 -> 1.875 px, 25 % below 2.5 px
    assert sp["reduction_percent_at"]["0.2"] == pytest.approx(25.0, abs=0.1)
    assert len(list((tmp_path / "maps").glob("*_error.png"))) == 2
    assert any("removing 6 %" in line for line in summary_lines(report))
    write_report(tmp_path / "r.json", report)
    assert json.loads((tmp_path / "r.json").read_text())["count"] == 2
    one = evaluate(lambda l, r: np.zeros(l.shape[:2], np.float32), data, limit=1,
                   progress=False)
    assert one["count"] == 1 and "sparsification" not in one


def test_evaluate_errors():
    data = SyntheticStereo(1, (32, 48))
    with pytest.raises(DeepPrunerInputError, match="prediction has shape"):
        evaluate(lambda l, r: (np.zeros((3, 3)), None), data, progress=False)
    with pytest.raises(DeepPrunerInputError, match="no samples"):
        evaluate(lambda l, r: None, SyntheticStereo(0), progress=False)
    with pytest.raises(DeepPrunerInputError, match="none of the 1 samples"):
        evaluate(lambda l, r: np.zeros(l.shape[:2]), data, max_disp=0.1, progress=False)


def test_evaluate_cli_end_to_end(tmp_path, capsys):
    pytest.importorskip("deeppruner.network.model")
    root = tmp_path / "syn"
    write_sceneflow_layout(root, 2, (256, 256), seed=0)
    out = tmp_path / "report.json"
    rc = main(["evaluate", "--dataset", "synthetic", "--root", str(root), "--json", str(out),
               "--quiet"])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["count"] == 2 and report["dataset"] == "synthetic"
    assert all(e["seconds"] > 0 for e in report["per_image"])
    # Values, recomputed independently: the default model and seed on each pair, the metrics
    # by hand (numpy), the means over pairs and the sparsification curve's AUSE.
    from deeppruner.data import open_dataset
    from deeppruner.inference.loading import load_predictor

    predictor = load_predictor(None)
    samples = list(open_dataset("synthetic", root))
    assert [e["name"] for e in report["per_image"]] == [s.name for s in samples]
    epes, d1s, auses = [], [], []
    for sample, entry in zip(samples, report["per_image"]):
        disp, unc = predictor.predict(sample.left, sample.right, seed=0)
        valid = sample.valid & np.isfinite(sample.disparity)
        err = np.abs(disp.astype(np.float64) - sample.disparity)[valid]
        epes.append(err.mean())
        d1s.append(100 * ((err > 3) & (err > 0.05 * sample.disparity[valid])).mean())
        noc = sample.extra["noc"] & valid
        m = entry["metrics"]
        assert m["epe_all"] == pytest.approx(epes[-1], rel=1e-6)
        assert m["d1_all"] == pytest.approx(d1s[-1], abs=1e-9)
        assert m["epe_noc"] == pytest.approx(np.abs(disp.astype(np.float64) - sample.disparity)[noc].mean(), rel=1e-6)
        assert m["bad3_noc"] == pytest.approx(100 * (np.abs(disp - sample.disparity)[noc] > 3).mean(), abs=1e-9)
        auses.append(entry["ause_d1"])
    assert report["mean"]["epe_all"] == pytest.approx(np.mean(epes), rel=1e-6)
    assert report["mean"]["d1_all"] == pytest.approx(np.mean(d1s), rel=1e-6)
    assert report["sparsification"]["d1"]["ause"] == pytest.approx(np.mean(auses), rel=1e-6)
    # The embedded model is weak but trained: far from the ~55 px of random weights (README).
    assert 1.0 < report["mean"]["epe_all"] < 30.0


def test_evaluate_synthetic_seed_and_filter_options(tmp_path):
    """``--synthetic-seed`` picks the generated set (validation sets are not the held-out one);
    ``--filter`` reaches the predictor and the report."""
    from deeppruner.data import SyntheticStereo
    from deeppruner.evaluation.metrics import epe
    from deeppruner.inference.loading import load_predictor

    out = tmp_path / "r.json"
    assert main(["evaluate", "--dataset", "synthetic", "--count", "1", "--size", "256", "256",
                 "--synthetic-seed", "5", "--filter", "none", "--json", str(out), "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert report["model"]["filter"] == "none"
    predictor = load_predictor(None, filter="none")
    scores = {}
    for seed in (0, 5):
        sample = SyntheticStereo(1, (256, 256), seed=seed, version=1)[0]
        scores[seed] = epe(predictor.predict(sample.left, sample.right, seed=0)[0], sample.disparity, sample.valid)
    assert report["mean"]["epe_all"] == pytest.approx(scores[5], rel=1e-5)
    assert abs(scores[5] - scores[0]) > 1e-3  # another set indeed


def test_evaluate_cli_bad_input(tmp_path, capsys):
    rc = main(["evaluate", "--dataset", "kitti2015", "--root", str(tmp_path / "missing")])
    assert rc == 2
    assert "missing" in capsys.readouterr().err


def _kitti2015(root, ids, drop_noc=()):
    from deeppruner.io import write_image, write_kitti_disparity

    rng = np.random.default_rng(0)
    for i in ids:
        frame = f"{i:06d}_10.png"
        write = {"image_2": None, "image_3": None}
        for folder in write:
            (root / "training" / folder).mkdir(parents=True, exist_ok=True)
            write_image(root / "training" / folder / frame, rng.integers(0, 256, (6, 8, 3), dtype=np.uint8))
        for folder in ("disp_occ_0", "disp_noc_0"):
            if folder == "disp_noc_0" and i in drop_noc:
                continue
            (root / "training" / folder).mkdir(parents=True, exist_ok=True)
            write_kitti_disparity(root / "training" / folder / frame, np.full((6, 8), 4.0, np.float32))


def test_missing_noc_ground_truth_is_counted_not_hidden(tmp_path):
    """One of two pairs lacks disp_noc: the noc mean covers 1 pair, and the report says so."""
    from deeppruner.data import Kitti2015

    _kitti2015(tmp_path, ids=(0, 1), drop_noc=(1,))
    data = Kitti2015(tmp_path)
    report = evaluate(lambda l, r: np.full(l.shape[:2], 5.0, np.float32), data, progress=False)
    assert report["count"] == 2
    assert report["metric_counts"]["epe_all"] == 2 and report["metric_counts"]["epe_noc"] == 1
    assert report["regions_missing"] == {"noc": ["000001"]}
    lines = summary_lines(report)
    assert any(line.strip().startswith("noc:") and "only 1 of 2 pairs have noc ground truth" in line
               for line in lines), lines
    assert not any(line.strip().startswith("all:") and "only" in line for line in lines)


def test_combined_error_maps_and_names_keep_their_source(tmp_path):
    from deeppruner.data import ConcatDataset, Kitti2015

    _kitti2015(tmp_path / "a", ids=(0,))
    _kitti2015(tmp_path / "b", ids=(0,))
    first, second = Kitti2015(tmp_path / "a"), Kitti2015(tmp_path / "b")
    second.name = "kitti2012"  # two parts whose files share the name 000000, as in --split combined
    data = ConcatDataset([second, first], name="kitti-combined")
    report = evaluate(lambda l, r: np.full(l.shape[:2], 5.0, np.float32), data, progress=False,
                      error_map_dir=tmp_path / "maps")
    assert [e["name"] for e in report["per_image"]] == ["kitti2012/000000", "kitti2015/000000"]
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == [
        "kitti2012_000000_error.png", "kitti2015_000000_error.png"]


@pytest.mark.parametrize("case", ["json-dir", "error-maps-file", "device", "no-weights"])
def test_evaluate_cli_refuses_before_the_run(tmp_path, capsys, monkeypatch, case):
    """Outputs, device and weights are checked before any pair is predicted."""
    import deeppruner.evaluation.evaluate as evaluation

    def must_not_run(*args, **kwargs):
        raise AssertionError("evaluate ran although an option was bad")

    monkeypatch.setattr(evaluation, "evaluate", must_not_run)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    argv = ["evaluate", "--dataset", "synthetic", "--count", "1", "--size", "64", "64", "--quiet"]
    extra, expected = {
        "json-dir": (["--json", str(tmp_path / "nonexistent" / "x.json")], "does not exist"),
        "error-maps-file": (["--error-maps", str(a_file)], f"{a_file}: --error-maps folder is an existing file"),
        "device": (["--device", "tpu"], "--device tpu: unknown device"),
        "no-weights": (["--model", "fast-sceneflow"], "fast-sceneflow: no trained weights ship"),
    }[case]
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("deeppruner evaluate: error: ") and err.count("\n") == 1, err
    assert expected in err, err


def test_the_summary_counts_the_pairs_the_wrappers_changed(tmp_path):
    from deeppruner.data import Kitti2015

    _kitti2015(tmp_path, ids=(0, 1))
    report = evaluate(lambda l, r: np.full(l.shape[:2], 5.0, np.float32), Kitti2015(tmp_path), progress=False)
    assert not any("shrunk" in line or "misaligned" in line for line in summary_lines(report))
    report.update(vertically_misaligned_pairs=1, downscaled_pairs=2)
    lines = summary_lines(report)
    assert any("vertically misaligned" in line and line.endswith(": 1 pairs") for line in lines), lines
    assert any("shrunk by --scale auto" in line and line.endswith(": 2 pairs") for line in lines), lines
