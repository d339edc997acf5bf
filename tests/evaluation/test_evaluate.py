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
    assert {"epe_all", "d1_all", "bad3_noc"} <= set(report["mean"])
    assert all(e["seconds"] > 0 for e in report["per_image"])
    assert "sparsification" in report and np.isfinite(report["sparsification"]["d1"]["ause"])


def test_evaluate_cli_bad_input(tmp_path, capsys):
    rc = main(["evaluate", "--dataset", "kitti2015", "--root", str(tmp_path / "missing")])
    assert rc == 2
    assert "missing" in capsys.readouterr().err
