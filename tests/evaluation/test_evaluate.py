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


def test_evaluate_cli_bad_input(tmp_path, capsys):
    rc = main(["evaluate", "--dataset", "kitti2015", "--root", str(tmp_path / "missing")])
    assert rc == 2
    assert "missing" in capsys.readouterr().err
