"""``deeppruner predict --ray`` on a local Ray cluster and ``--skip-existing``."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from PIL import Image

from deeppruner import cli
from deeppruner.inference.distributed import expected_outputs, pending_pairs
from deeppruner.inference.pairs import find_pairs
from deeppruner.inference.running import SaveOptions
from deeppruner.inference.outputs import Calibration

ASSETS = Path(__file__).resolve().parents[2] / "src" / "deeppruner" / "assets"
FLAGS = ["--format", "png16,npy", "--uncertainty", "--depth", "--focal", "200", "--baseline", "0.3",
         "--ply", "--quiet"]


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 256x256 crops of the demo pair in L/ and R/."""
    root = tmp_path_factory.mktemp("ray_pairs")
    for side, sub in (("left", "L"), ("right", "R")):
        (root / sub).mkdir()
        img = Image.open(ASSETS / f"demo_{side}.png").convert("RGB")
        for i in range(3):
            img.crop((60 * i, 32, 60 * i + 256, 288)).save(root / sub / f"{i:06d}.png")
    return root


def _mtimes(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(folder.iterdir())}


def test_expected_outputs_match_what_predict_writes(folders, tmp_path):
    out = tmp_path / "out"
    assert cli.main(["predict", str(folders / "L" / "000000.png"), str(folders / "R" / "000000.png"),
                     "-o", str(out), "--color", *FLAGS]) == 0
    options = SaveOptions(formats=("png16", "npy"), color=True, uncertainty=True,
                          calibration=Calibration(200, 0.3), ply=True)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        p.name for p in expected_outputs(out / "000000", options))
    pairs = find_pairs(folders / "L", folders / "R")
    assert pending_pairs(pairs, out, options) == pairs[1:]
    (out / "000000.ply").unlink()
    assert pending_pairs(pairs, out, options) == pairs


def test_ray_equals_local_and_skip_existing_resumes(folders, tmp_path):
    pytest.importorskip("ray.data")
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "-o", str(local), *FLAGS]) == 0
    # A "crashed" run that finished pair 000000 only.
    remote.mkdir()
    for p in local.glob("000000*"):
        shutil.copy2(p, remote / p.name)
    first = _mtimes(remote)
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "-o", str(remote), "--ray",
                     "--ray-workers", "1", "--skip-existing", *FLAGS]) == 0
    after = _mtimes(remote)
    assert sorted(after) == sorted(p.name for p in local.iterdir())
    assert {k: after[k] for k in first} == first  # the finished pair was not rewritten
    for p in local.iterdir():
        assert (remote / p.name).read_bytes() == p.read_bytes(), p.name
    # Everything is there now: a re-run writes nothing (and needs no cluster).
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "-o", str(remote), "--ray",
                     "--skip-existing", *FLAGS]) == 0
    assert _mtimes(remote) == after


def test_ray_option_errors(folders, capsys):
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "--ray-workers", "2"]) == 2
    assert "--ray-workers: only used with --ray" in capsys.readouterr().err
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "--ray", "--ray-workers", "0",
                     "--quiet"]) == 2
    assert "--ray-workers: must be at least 1" in capsys.readouterr().err


def test_ray_checks_the_calibration_against_the_images_before_anything(folders, tmp_path, capsys):
    """A KITTI calibration for 1242x375 images is refused for 256x256 pairs on the Ray path too."""
    calib = tmp_path / "calib_cam_to_cam.txt"
    calib.write_text("S_rect_02: 1242 375\nP_rect_02: 721.5 0 609.6 0 0 721.5 172.9 0 0 0 1 0\n"
                     "S_rect_03: 1242 375\nP_rect_03: 721.5 0 609.6 -384.4 0 721.5 172.9 0 0 0 1 0\n")
    out = tmp_path / "out"
    assert cli.main(["predict", str(folders / "L"), str(folders / "R"), "-o", str(out), "--ray", "--depth",
                     "--calib", str(calib), "--quiet"]) == 2
    assert "is for 1242x375" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())
