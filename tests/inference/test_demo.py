"""``deeppruner demo`` runs on the shipped pair and reports honestly."""

from __future__ import annotations

import numpy as np

from deeppruner import cli
from deeppruner.network.model import load_model
from deeppruner.inference.demo import DEMO_SIZE, demo_asset_paths
from deeppruner.io import read_image, read_kitti_disparity, read_pfm


def test_shipped_assets_are_small_and_consistent():
    paths = demo_asset_paths()
    assert all(p.is_file() for p in paths.values())
    assert sum(p.stat().st_size for p in paths.values()) < 1_000_000
    left, right = read_image(paths["left"]), read_image(paths["right"])
    gt, valid = read_kitti_disparity(paths["gt"])
    assert left.shape == right.shape == (*DEMO_SIZE, 3) and gt.shape == DEMO_SIZE
    assert valid.all() and 1 < gt.min() and gt.max() < 192


def test_demo_writes_outputs_and_prints_stages(tmp_path, capsys):
    assert cli.main(["demo", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    names = ["demo_disp.png", "demo_disp.pfm", "demo_disp_color.png", "demo_unc.png",
             "demo_unc.pfm", "demo_unc_color.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
    for name in names:
        assert str(tmp_path / name) in out
    assert "load " in out and "inference " in out and "writing " in out
    assert "EPE " in out and "D1 " in out
    trained = load_model("fast-kitti").weights_source != "random initialisation"
    assert ("UNTRAINED" in out) != trained
    disp = read_pfm(tmp_path / "demo_disp.pfm")
    assert disp.shape == DEMO_SIZE and np.isfinite(disp).all()
    assert read_image(tmp_path / "demo_disp_color.png").shape == (*DEMO_SIZE, 3)


def test_default_output_folders_are_ignored_and_documented():
    """The folders ``demo`` and ``predict`` write by default are in .gitignore and the README."""
    from pathlib import Path

    from deeppruner.cli.demo import DEFAULT_OUT_DIR as DEMO_DIR
    from deeppruner.cli.predict import DEFAULT_OUT_DIR as PREDICT_DIR

    root = Path(__file__).resolve().parents[2]
    ignored = (root / ".gitignore").read_text().split()
    readme = (root / "README.md").read_text()
    for folder in (DEMO_DIR, PREDICT_DIR):
        assert f"/{folder}/" in ignored, folder
        assert f"`{folder}" in readme, folder
