"""``deeppruner predict`` end to end: formats, options, pair modes, sizes and every error case."""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from deeppruner import cli
from deeppruner.inference.filtering import FINAL_MEDIAN, filter_disparity
from deeppruner.inference.planes import refine_with_planes
from deeppruner.network.model import load_model
from deeppruner.network.patchmatch import make_patch_match_noise
from deeppruner.io import read_image, read_kitti_disparity, read_pfm
from deeppruner.network.weights import save_weights


def _pair(h: int, w: int, disparity: int = -6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random texture seen at ``disparity`` px everywhere (left column x is right column x - d).

    The default, a negative disparity, is a pair no network can match, so its map is arbitrary
    and spans many disparities: enough for the tests of the command line's plumbing, which
    compare it with the library on the same pair.
    """
    rng = np.random.default_rng(seed)
    shift = abs(disparity)
    scene = rng.integers(0, 256, (h, w + shift, 3), dtype=np.uint8)
    unshifted, shifted = np.ascontiguousarray(scene[:, :w]), np.ascontiguousarray(scene[:, shift:])
    return (unshifted, shifted) if disparity >= 0 else (shifted, unshifted)


def _save_pair(folder: Path, name: str, h: int, w: int, seed: int = 0,
               disparity: int = -6) -> tuple[Path, Path]:
    left, right = _pair(h, w, disparity=disparity, seed=seed)
    (folder / "L").mkdir(parents=True, exist_ok=True)
    (folder / "R").mkdir(parents=True, exist_ok=True)
    lp, rp = folder / "L" / name, folder / "R" / name
    Image.fromarray(left).save(lp)
    Image.fromarray(right).save(rp)
    return lp, rp


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A fast-kitti checkpoint with fixed (seeded) weights, so every load gives one model."""
    torch.manual_seed(1234)
    path = tmp_path_factory.mktemp("ckpt") / "fast_kitti.pt"
    save_weights(load_model("fast-kitti"), path)
    yield path
    shutil.rmtree(path.parent, ignore_errors=True)


@pytest.fixture(scope="module")
def model(ckpt: Path):
    return load_model("fast-kitti", ckpt)


def _reference(model, left_path: Path, right_path: Path, seed: int = 0, filtered: bool = True):
    """What predict writes: the network's map, then (the default ``--filter median``) the filter,
    and (the default ``--planes auto``) the plane stage and its final median, the uncertainty
    grown by how far those two moved each pixel."""
    left, right = read_image(left_path), read_image(right_path)
    ph, pw = model.padded_size(*left.shape[:2])
    noise = make_patch_match_noise(model.config, ph, pw, seed)
    disp, unc = model.predict(left.copy(), right.copy(), patch_match_noise=noise)
    if filtered:
        median = filter_disparity(disp, left, unc)
        disp = filter_disparity(refine_with_planes(median, left)[0], left, None, FINAL_MEDIAN)
        unc = np.hypot(unc, np.abs(disp - median)).astype(np.float32)
    return disp, unc


def _main(*argv: str) -> int:
    return cli.main([str(a) for a in argv])


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# --------------------------------------------------------------------------- outputs

def test_every_format_and_option_matches_model_predict(tmp_path, ckpt, model, capsys):
    lp, rp = _save_pair(tmp_path, "scene.png", 256, 256)
    out = tmp_path / "out"
    rc = _main("predict", lp, rp, "-o", out, "--model", ckpt, "--format", "png16,pfm,npy",
               "--color", "--uncertainty", "--depth", "--focal", "500", "--baseline", "0.25",
               "--ply", "--quiet", "--precision", "exact")
    assert rc == 0, capsys.readouterr().err
    assert _files(out) == sorted([
        "scene.ply", "scene_depth.npy", "scene_depth.pfm", "scene_depth.png", "scene_disp.npy",
        "scene_disp.pfm", "scene_disp.png", "scene_disp_color.png", "scene_unc.npy", "scene_unc.pfm",
        "scene_unc.png", "scene_unc_color.png"])
    disp, unc = _reference(model, lp, rp)
    np.testing.assert_array_equal(np.load(out / "scene_disp.npy"), disp)
    np.testing.assert_array_equal(read_pfm(out / "scene_disp.pfm"), disp)
    png, valid = read_kitti_disparity(out / "scene_disp.png")
    ok = disp > 0
    assert np.array_equal(valid, np.round(disp.astype(np.float64) * 256) >= 1)  # KITTI: 0 = invalid
    # Random weights can exceed the format's 65535/256 px ceiling, where it saturates.
    top = 65535 / 256
    assert np.abs(png - np.minimum(disp, top)).max() <= 1 / 512 + 1e-5
    np.testing.assert_array_equal(read_pfm(out / "scene_unc.pfm"), unc)
    depth = np.load(out / "scene_depth.npy")
    np.testing.assert_allclose(depth[ok], 500 * 0.25 / disp[ok], rtol=1e-5)
    assert (depth[~ok] == 0).all()
    colour = read_image(out / "scene_disp_color.png")
    assert colour.shape == (256, 256, 3)
    head = (out / "scene.ply").read_bytes()[:300].decode("ascii", "replace")
    assert "binary_little_endian" in head and f"element vertex {int(ok.sum())}" in head


def test_default_is_png16_only_and_seed_changes_noise(tmp_path, ckpt, model):
    lp, rp = _save_pair(tmp_path, "a.png", 256, 256)
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--model", ckpt, "--quiet",
                 "--seed", "3", "--format", "npy", "--precision", "exact") == 0
    assert _files(tmp_path / "o") == ["a_disp.npy"]
    disp3, _ = _reference(model, lp, rp, seed=3)
    np.testing.assert_array_equal(np.load(tmp_path / "o" / "a_disp.npy"), disp3)


def test_precision_modes(tmp_path, ckpt, model, capsys):
    """fp32 kernels give the exact model's map up to rounding; bf16 runs and stays close; the
    default (auto) is DEFAULT_PRECISION's map.

    On CPUs without bfloat16 (no AVX512-BF16 / AMX) ``--precision bf16`` must be the clear
    one-line error instead.
    """
    from deeppruner.inference import DEFAULT_PRECISION

    # A pair the network can match (disparity 6): on the unmatchable one every pixel is a
    # near-tie, where summation order alone flips samples at random (see below).
    lp, rp = _save_pair(tmp_path, "p.png", 256, 320, disparity=6)
    exact, _ = _reference(model, lp, rp, filtered=False)
    maps = {}
    has_bf16 = torch.ops.mkldnn._is_mkldnn_bf16_supported()
    if not has_bf16:
        assert _main("predict", lp, rp, "-o", tmp_path / "bf", "--model", ckpt, "--precision", "bf16") == 2
        assert "--precision bf16: this CPU has no bfloat16 support" in capsys.readouterr().err
        assert _files(tmp_path / "bf") == []
    for precision in ("fp32", "bf16", "default") if has_bf16 else ("fp32", "default"):
        extra = () if precision == "default" else ("--precision", precision)
        out = tmp_path / precision
        assert _main("predict", lp, rp, "-o", out, "--model", ckpt, "--format", "npy", "--quiet",
                     "--filter", "none", *extra) == 0
        maps[precision] = np.load(out / "p_disp.npy")
    fp32_diff = np.abs(maps["fp32"] - exact)
    # Summation order only: pixels move by hundredths of a pixel; an integer sample flip moves
    # some by more, and is allowed for a tiny share.  Measured on an AVX2-only EPYC with the
    # embedded Fast file at 2 threads: mean 0.0000 px, 99th percentile 0.000 px, none over 0.5 px.
    # On the unmatchable pair the same kernels gave 0.038 px mean at 2 threads and 0.000 at 1
    # thread with an earlier Fast file (benchmarks/precision_pairs.py; NOTES_train.md), with no
    # difference in held-out accuracy.
    assert fp32_diff.mean() < 0.01
    assert np.quantile(fp32_diff, 0.99) < 0.15 and (fp32_diff > 0.5).mean() < 0.005
    if "bf16" in maps:
        assert not np.array_equal(maps["bf16"], exact) and np.isfinite(maps["bf16"]).all()
        assert np.abs(maps["bf16"] - exact).mean() < 1.0
    np.testing.assert_array_equal(maps["default"], maps[DEFAULT_PRECISION])


def test_folder_mode_matches_by_name_with_progress(tmp_path, ckpt, capsys):
    for i, name in enumerate(["000001.png", "000002.png"]):
        _save_pair(tmp_path, name, 100, 120, seed=i)
    rc = _main("predict", tmp_path / "L", tmp_path / "R", "-o", tmp_path / "o", "--model", ckpt)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert _files(tmp_path / "o") == ["000001_disp.png", "000002_disp.png"]
    assert "2/2" in captured.err  # tqdm bar
    assert "2 pair(s)" in captured.out


def test_glob_mode(tmp_path, ckpt):
    for i, name in enumerate(["x_0.png", "x_1.png"]):
        _save_pair(tmp_path, name, 100, 100, seed=i)
    rc = _main("predict", f"{tmp_path}/L/x_*.png", f"{tmp_path}/R/x_*.png", "-o", tmp_path / "o",
               "--model", ckpt, "--quiet")
    assert rc == 0
    assert _files(tmp_path / "o") == ["x_0_disp.png", "x_1_disp.png"]


def test_missing_partner_in_folder_is_named(tmp_path, ckpt, capsys):
    _save_pair(tmp_path, "a.png", 64, 64)
    lp, _ = _save_pair(tmp_path, "b.png", 64, 64)
    (tmp_path / "R" / "b.png").unlink()
    assert _main("predict", tmp_path / "L", tmp_path / "R", "-o", tmp_path / "o", "--model", ckpt) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(lp) in err and "no right image" in err
    assert _files(tmp_path / "o") == []


@pytest.mark.parametrize("size", [(260, 300), (100, 100), (17, 333)])
def test_odd_sizes_are_padded_and_cropped(tmp_path, ckpt, model, size):
    lp, rp = _save_pair(tmp_path, "odd.png", *size)
    assert _main("predict", lp, rp, "-o", tmp_path, "--model", ckpt, "--format", "npy", "--quiet",
                 "--precision", "exact") == 0
    disp = np.load(tmp_path / "odd_disp.npy")
    assert disp.shape == size
    if size == (260, 300):  # one reference run is enough: cropping is the same code for all
        np.testing.assert_array_equal(disp, _reference(model, lp, rp)[0])


@pytest.mark.slow
def test_kitti_size(tmp_path, ckpt):
    lp, rp = _save_pair(tmp_path, "k.png", 375, 1242)
    assert _main("predict", lp, rp, "-o", tmp_path, "--model", ckpt, "--format", "npy", "--quiet") == 0
    assert np.load(tmp_path / "k_disp.npy").shape == (375, 1242)


def test_gray_rgba_and_16bit_inputs(tmp_path, ckpt):
    left, right = _pair(64, 80)
    grey_l = Image.fromarray(left[:, :, 0]).convert("I;16")
    grey_r = Image.fromarray(right).convert("RGBA")
    grey_l.save(tmp_path / "l.png")
    grey_r.save(tmp_path / "r.png")
    assert _main("predict", tmp_path / "l.png", tmp_path / "r.png", "-o", tmp_path / "o",
                 "--model", ckpt, "--quiet") == 0
    assert read_kitti_disparity(tmp_path / "o" / "l_disp.png")[0].shape == (64, 80)


def test_calibration_file_depth(tmp_path, ckpt):
    lp, rp = _save_pair(tmp_path, "c.png", 64, 64)
    calib = tmp_path / "calib.txt"
    calib.write_text("cam0=[1000 0 30; 0 1000 31; 0 0 1]\ncam1=[1000 0 32; 0 1000 31; 0 0 1]\n"
                     "doffs=2\nbaseline=200\nwidth=64\nheight=64\n")
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--model", ckpt, "--depth", "--calib",
                 calib, "--format", "npy", "--ply", "--ply-ascii", "--quiet") == 0
    disp = np.load(tmp_path / "o" / "c_disp.npy")
    depth = np.load(tmp_path / "o" / "c_depth.npy")
    np.testing.assert_allclose(depth, 1000 * 0.2 / (disp + 2), rtol=1e-5)
    assert (tmp_path / "o" / "c.ply").read_text().startswith("ply\nformat ascii 1.0")


def test_video_two_views_and_side_by_side(tmp_path, ckpt):
    iio = pytest.importorskip("imageio.v2", reason="video extra (imageio) not installed")
    pytest.importorskip("imageio_ffmpeg", reason="video extra (imageio-ffmpeg) not installed")
    frames = [_pair(48, 64, seed=i) for i in range(2)]
    for name, view in (("left.mp4", 0), ("right.mp4", 1)):
        with iio.get_writer(tmp_path / name, format="FFMPEG", fps=4, macro_block_size=1,
                            ffmpeg_log_level="error") as w:
            for f in frames:
                w.append_data(f[view])
    with iio.get_writer(tmp_path / "sbs.mp4", format="FFMPEG", fps=4, macro_block_size=1,
                        ffmpeg_log_level="error") as w:
        for f in frames:
            w.append_data(np.concatenate(f, axis=1))
    assert _main("predict", "--video", tmp_path / "left.mp4", tmp_path / "right.mp4", "-o",
                 tmp_path / "o", "--model", ckpt, "--uncertainty", "--quiet") == 0
    assert _main("predict", "--video", tmp_path / "sbs.mp4", "--side-by-side", "-o",
                 tmp_path / "o", "--model", ckpt, "--quiet") == 0
    for name in ("left_disp.mp4", "left_unc.mp4", "sbs_disp.mp4"):
        with iio.get_reader(tmp_path / "o" / name, format="FFMPEG") as r:
            got = [frame for frame in r]  # list(r) fails: the reader's length is inf
        assert len(got) == 2 and got[0].shape == (48, 64, 3)
    assert not [p for p in (tmp_path / "o").iterdir() if ".tmp" in p.name]


def test_console_script_subprocess(tmp_path, ckpt):
    lp, rp = _save_pair(tmp_path, "s.png", 64, 64)
    exe = shutil.which("deeppruner", path=str(Path(sys.executable).parent)) or "deeppruner"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run([exe, "predict", str(lp), str(rp), "-o", str(tmp_path / "o"), "--model",
                           str(ckpt), "--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "o" / "s_disp.png").is_file()
    bad = subprocess.run([exe, "predict", str(tmp_path / "nope.png"), str(rp)], capture_output=True,
                         text=True, env=env, timeout=300)
    assert bad.returncode == 2
    assert bad.stderr.strip() == f"deeppruner predict: error: {tmp_path / 'nope.png'}: file not found"


# --------------------------------------------------------------------------- errors

class _Marker:
    """Unpickling this would create a file: what a malicious checkpoint does."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _bad_inputs(tmp_path: Path, ckpt: Path) -> dict[str, tuple[list, str]]:
    lp, rp = _save_pair(tmp_path, "ok.png", 64, 64)
    big_l, _ = _save_pair(tmp_path, "big.png", 80, 64)
    trunc = tmp_path / "trunc.png"
    trunc.write_bytes(lp.read_bytes()[: len(lp.read_bytes()) // 2])
    text = tmp_path / "notes.png"
    text.write_text("this is not an image\n")
    thin = tmp_path / "thin.png"
    Image.fromarray(np.zeros((1, 300, 3), np.uint8)).save(thin)
    thin_r = tmp_path / "thin_r.png"
    shutil.copy(thin, thin_r)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(ckpt.read_bytes()[:5000])
    evil = tmp_path / "evil.pt"
    torch.save({"state_dict": {"w": torch.zeros(1)}, "payload": _Marker(str(tmp_path / "PWNED"))}, evil)
    return {
        "missing": ([tmp_path / "missing.png", rp], f"{tmp_path / 'missing.png'}: file not found"),
        "truncated": ([trunc, rp], f"{trunc}: not a readable image"),
        "non-image": ([text, rp], f"{text}: not a readable image"),
        "sizes": ([big_l, rp], f"{big_l} is 64x80 but {rp} is 64x64"),
        "thin": ([thin, thin_r], f"{thin}: image is 300x1"),
        "wrong-variant": ([lp, rp, "--model", ckpt, "--preset", "best-kitti"],
                          f"{ckpt}: this is a DeepPruner-fast checkpoint"),
        "corrupt": ([lp, rp, "--model", corrupt], f"{corrupt}: corrupt or not a PyTorch checkpoint"),
        "pickled-code": ([lp, rp, "--model", evil, "--preset", "fast-kitti"],
                         f"{evil}: not a loadable checkpoint"),
        "ply-no-depth": ([lp, rp, "--ply"], "--ply: needs depth"),
        "format": ([lp, rp, "--format", "png16,tiff"], "--format: unknown format tiff"),
        "no-model": ([lp, rp, "--model", tmp_path / "none.pt"], f"{tmp_path / 'none.pt'}: no such checkpoint"),
    }


CASES = ["missing", "truncated", "non-image", "sizes", "thin", "wrong-variant", "corrupt",
         "pickled-code", "ply-no-depth", "format", "no-model"]


@pytest.mark.parametrize("case", CASES)
def test_errors_are_one_line_exit_2_no_output(tmp_path, ckpt, capsys, case):
    argv, expected = _bad_inputs(tmp_path, ckpt)[case]
    if "--model" not in argv:
        argv = argv + ["--model", ckpt]
    out = tmp_path / "out"
    extra = [] if "--format" in argv else ["--format", "png16,pfm,npy"]
    rc = _main("predict", *argv, "-o", out, *extra)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("deeppruner predict: error: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert "Traceback" not in err
    assert _files(out) == []
    assert not (tmp_path / "PWNED").exists()


def test_too_large_for_memory_is_refused(tmp_path, ckpt, capsys, monkeypatch):
    import deeppruner.inference.memory as memory

    lp, rp = _save_pair(tmp_path, "huge.png", 64, 64)
    monkeypatch.setattr(memory, "available_memory_bytes", lambda device="cpu": 100 * 2 ** 20)
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--model", ckpt) == 2
    err = capsys.readouterr().err
    assert f"{lp}: image of 64x64 needs about" in err and "0.1 GiB is available" in err
    assert _files(tmp_path / "o") == []


def test_memory_estimate_grows_with_size():
    from deeppruner.network.config import DeepPrunerConfig
    from deeppruner.inference.memory import available_memory_bytes, estimate_memory_bytes

    fast = DeepPrunerConfig.preset("fast-kitti")
    best = DeepPrunerConfig.preset("best-kitti")
    assert estimate_memory_bytes(fast, 10, 10) == estimate_memory_bytes(fast, 256, 256)
    assert estimate_memory_bytes(fast, 375, 1242) < estimate_memory_bytes(best, 375, 1242)
    assert estimate_memory_bytes(fast, 20000, 40000) > 2 ** 40
    have = available_memory_bytes()
    assert have is None or have > 0


def test_pickle_payload_really_would_run(tmp_path):
    # Guards the test above: the crafted object does create the marker when unpickled.
    pickle.loads(pickle.dumps(_Marker(str(tmp_path / "marker")))).close()
    assert (tmp_path / "marker").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on machines without CUDA")
def test_cuda_requested_without_cuda(tmp_path, capsys):
    lp, rp = _save_pair(tmp_path, "g.png", 32, 32)
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--device", "cuda") == 2
    assert "--device cuda: CUDA is not available" in capsys.readouterr().err


# --------------------------------------------------------------------------- issue 16: trust

def _one_line_error(capsys, command: str = "predict") -> str:
    err = capsys.readouterr().err
    assert err.startswith(f"deeppruner {command}: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("argv, expected", [
    (["--model", "fast-sceneflow"], "fast-sceneflow: no trained weights ship for this preset"),
    (["--preset", "fast-sceneflow"], "fast-sceneflow: no trained weights ship for this preset"),
    (["--model", "fast-kitti", "--preset", "best-kitti"], "--model fast-kitti and --preset best-kitti name two"),
    (["--device", "tpu"], "--device tpu: unknown device"),
])
def test_untrustworthy_model_options_are_refused(tmp_path, capsys, argv, expected):
    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--quiet", *argv) == 2
    assert expected in _one_line_error(capsys)
    assert _files(tmp_path / "o") == []


def test_random_weights_only_when_asked_and_reproducible(tmp_path):
    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)
    for out in ("a", "b"):
        assert _main("predict", lp, rp, "-o", tmp_path / out, "--model", "fast-sceneflow",
                     "--random-weights", "--format", "npy", "--quiet") == 0
    np.testing.assert_array_equal(np.load(tmp_path / "a" / "p_disp.npy"), np.load(tmp_path / "b" / "p_disp.npy"))


def test_output_location_problems_are_one_line(tmp_path, ckpt, capsys, monkeypatch):
    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert _main("predict", lp, rp, "-o", a_file, "--model", ckpt, "--quiet") == 2
    assert f"{a_file}: -o/--output-dir folder is an existing file" in _one_line_error(capsys)
    assert _main("demo", "-o", a_file) == 2
    assert f"{a_file}: -o/--output-dir folder is an existing file" in _one_line_error(capsys, "demo")
    # A read-only folder (simulated: the tests may run as root, who can write anywhere).
    import errno
    import tempfile

    read_only = tmp_path / "ro"
    read_only.mkdir()
    real_mkstemp = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        if Path(kwargs.get("dir", ".")) == read_only:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    assert _main("predict", lp, rp, "-o", read_only, "--model", ckpt, "--quiet") == 2
    assert f"{read_only}: -o/--output-dir folder is not writable (Permission denied)" in _one_line_error(capsys)
    assert list(read_only.iterdir()) == []


def test_disk_full_is_one_line_and_leaves_no_partial_file(tmp_path, ckpt, capsys, monkeypatch):
    import errno

    from PIL import Image as PILImage

    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)

    def full_disk(self, fp, *args, **kwargs):
        Path(fp).write_bytes(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(PILImage.Image, "save", full_disk)
    out = tmp_path / "o"
    assert _main("predict", lp, rp, "-o", out, "--model", ckpt, "--format", "npy,png16", "--quiet") == 2
    err = _one_line_error(capsys)
    assert f"{out / 'p_disp.png'}: cannot write (No space left on device)" in err
    # Neither the partial PNG (nor its temporary file) nor the pair's NPY written before it is left.
    assert sorted(p.name for p in out.iterdir()) == []


def _calib_case(tmp_path: Path, case: str) -> Path:
    calib = tmp_path / f"{case}.txt"
    if case == "middlebury-size":
        calib.write_text("cam0=[1000 0 30; 0 1000 31; 0 0 1]\ndoffs=2\nbaseline=200\nwidth=640\nheight=480\n")
    elif case == "middlebury-no-doffs":
        calib.write_text("cam0=[1000 0 30; 0 1000 31; 0 0 1]\nbaseline=200\nwidth=64\nheight=64\n")
    elif case == "kitti-raw-size":
        p2 = "7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03"
        p3 = "7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03"
        calib.write_text(f"S_rect_02: 1.242000e+03 3.750000e+02\nP_rect_02: {p2}\nP_rect_03: {p3}\n")
    else:  # kitti benchmark calib: no size, principal point (609, 172) outside a 64x64 image
        calib.write_text("P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\n"
                         "P3: 721.5 0 609.6 -339.5 0 721.5 172.9 2.2 0 0 1 0.003\n")
    return calib


@pytest.mark.parametrize("case, expected", [
    ("middlebury-size", "image is 64x64 but the calibration {calib} is for 640x480"),
    ("middlebury-no-doffs", "{calib}: Middlebury calibration without doffs"),
    ("kitti-raw-size", "image is 64x64 but the calibration {calib} is for 1242x375"),
    ("kitti-benchmark", "principal point cx=609.6 outside it"),
])
def test_calibration_for_another_image_is_refused(tmp_path, ckpt, capsys, case, expected):
    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)
    calib = _calib_case(tmp_path, case)
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--model", ckpt, "--depth", "--calib", calib,
                 "--quiet") == 2
    assert expected.format(calib=calib) in _one_line_error(capsys)
    assert _files(tmp_path / "o") == []


def test_depth_png_is_millimetres_and_far_pixels_are_reported(tmp_path, ckpt, capsys):
    from deeppruner.inference.outputs import disparity_to_depth

    lp, rp = _save_pair(tmp_path, "p.png", 64, 64)
    # focal * baseline = 1300 px m: depth 1300/d m, beyond 65.535 m wherever d < 19.8 px.
    assert _main("predict", lp, rp, "-o", tmp_path / "o", "--model", ckpt, "--depth", "--focal", "650",
                 "--baseline", "2", "--format", "png16,npy", "--quiet") == 0
    err = capsys.readouterr().err
    disp = np.load(tmp_path / "o" / "p_disp.npy")
    depth = disparity_to_depth(disp, 650, 2).astype(np.float64)
    np.testing.assert_array_equal(depth, np.load(tmp_path / "o" / "p_depth.npy"))
    raw = np.asarray(Image.open(tmp_path / "o" / "p_depth.png")).astype(np.int64)
    fits = (depth > 0) & (np.round(depth * 1000) <= 65535)
    np.testing.assert_array_equal(raw[fits], np.round(depth[fits] * 1000))
    assert (raw[~fits] == 0).all()  # never a saturated 65535 for a farther pixel
    beyond = int(((depth > 0) & ~fits).sum())
    assert beyond > 0 and fits.any()  # both cases occur in this map
    assert f"deeppruner predict: warning: {tmp_path / 'o' / 'p_depth.png'}: {beyond} pixel(s) deeper than 65.535 written as 0" in err


# --------------------------------------------------------------------------- vertical misalignment

def test_a_vertically_misaligned_pair_is_corrected_with_a_note(tmp_path, capsys):
    """The embedded Fast network on a synthetic pair whose right view sits 1.5 rows low."""
    from deeppruner.data import generate_pair
    from deeppruner.inference.alignment import resample_rows

    s = generate_pair(5, size=(256, 512), version=2, vertical_shift=0.0)
    lp, rp = tmp_path / "left.png", tmp_path / "right.png"
    Image.fromarray(s.left).save(lp)
    Image.fromarray(resample_rows(s.right, np.full((256, 512), -1.5, np.float32))).save(rp)
    errors = {}
    for mode in ("auto", "off"):
        out = tmp_path / mode
        assert _main("predict", lp, rp, "-o", out, "--model", "fast-kitti", "--filter", "none",
                     "--format", "npy", "--vertical-align", mode, "--quiet") == 0
        err = capsys.readouterr().err
        if mode == "auto":
            assert f"deeppruner predict: note: {lp}: the views were vertically misaligned by" in err
        else:
            assert "misaligned" not in err
        disp = np.load(out / "left_disp.npy")
        errors[mode] = np.abs(disp - s.disparity)[s.valid].mean()
    assert errors["auto"] < errors["off"] - 0.1, errors


def test_vertical_align_refuses_unknown_modes(tmp_path, capsys):
    lp, rp = _save_pair(tmp_path, "a.png", 256, 256)
    with pytest.raises(SystemExit) as exc:
        _main("predict", lp, rp, "--vertical-align", "sideways")
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--vertical-align: invalid choice: 'sideways'" in err[-1]


def test_scale_writes_input_size_maps_and_refuses_bad_values(tmp_path, ckpt, capsys):
    lp, rp = _save_pair(tmp_path, "s.png", 256, 512)
    out = tmp_path / "out"
    assert _main("predict", lp, rp, "-o", out, "--model", ckpt, "--format", "npy", "--scale", "0.5",
                 "--quiet", "--precision", "exact") == 0
    assert np.load(out / "s_disp.npy").shape == (256, 512)
    assert _main("predict", lp, rp, "-o", tmp_path / "bad", "--model", ckpt, "--scale", "0") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("--scale: must be above 0 and at most 1, got 0") and not (tmp_path / "bad").exists()


def test_scale_auto_shrinks_a_far_reaching_pair_with_a_note_and_leaves_a_near_one(tmp_path, ckpt, capsys):
    """``--scale auto`` gives ``--scale 0.75``'s maps for a 200 px pair and ``--scale 1``'s for a 60 px one."""
    common = ("--model", ckpt, "--format", "npy", "--quiet", "--precision", "exact", "--filter", "none",
              "--vertical-align", "off")
    for shift, same_as in ((200, "0.75"), (60, "1")):
        lp, rp = _save_pair(tmp_path, f"d{shift}.png", 256, 768, disparity=shift)
        maps = {}
        for scale in ("auto", same_as):
            out = tmp_path / f"{shift}_{scale}"
            assert _main("predict", lp, rp, "-o", out, "--scale", scale, *common) == 0
            err = capsys.readouterr().err
            if scale == "auto" and shift == 200:
                assert f"deeppruner predict: note: {lp}: disparities reach about 200 px" in err
                assert "predicted at --scale 0.75" in err
            else:
                assert "note:" not in err, err
            maps[scale] = np.load(out / f"d{shift}_disp.npy")
        assert maps["auto"].shape == (256, 768)
        np.testing.assert_array_equal(maps["auto"], maps[same_as])


def test_a_misaligned_video_gets_one_note(tmp_path, capsys):
    iio = pytest.importorskip("imageio.v2", reason="video extra (imageio) not installed")
    pytest.importorskip("imageio_ffmpeg", reason="video extra (imageio-ffmpeg) not installed")
    from deeppruner.data import generate_pair
    from deeppruner.inference.alignment import resample_rows

    s = generate_pair(5, size=(256, 512), version=2, vertical_shift=0.0)
    moved = resample_rows(s.right, np.full((256, 512), -1.5, np.float32))
    for name, view in (("left.mp4", s.left), ("right.mp4", moved)):
        with iio.get_writer(tmp_path / name, format="FFMPEG", fps=4, macro_block_size=1, quality=10,
                            ffmpeg_log_level="error") as w:
            for _ in range(2):
                w.append_data(view)
    assert _main("predict", "--video", tmp_path / "left.mp4", tmp_path / "right.mp4", "-o", tmp_path / "o",
                 "--model", "fast-kitti", "--filter", "none", "--quiet") == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if "note:" in line]
    assert len(notes) == 1 and notes[0].startswith("deeppruner predict: note: 2 of 2 frames; the first: the views "
                                                   "were vertically misaligned by"), notes


def test_scale_auto_chooses_once_for_a_whole_video(tmp_path, ckpt, capsys):
    iio = pytest.importorskip("imageio.v2", reason="video extra (imageio) not installed")
    pytest.importorskip("imageio_ffmpeg", reason="video extra (imageio-ffmpeg) not installed")
    far, near = _pair(256, 768, disparity=200, seed=1), _pair(256, 768, disparity=60, seed=2)
    for name, views in (("left.mp4", (far[0], near[0])), ("right.mp4", (far[1], near[1]))):
        with iio.get_writer(tmp_path / name, format="FFMPEG", fps=4, macro_block_size=1, quality=10,
                            ffmpeg_log_level="error") as w:
            for view in views:
                w.append_data(view)
    assert _main("predict", "--video", tmp_path / "left.mp4", tmp_path / "right.mp4", "-o", tmp_path / "o",
                 "--model", ckpt, "--filter", "none", "--vertical-align", "off", "--scale", "auto",
                 "--quiet") == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if "note:" in line]
    # the first (far) frame fixes 3/4 for both; the near second frame is not probed again
    assert len(notes) == 1 and "every frame predicted at --scale 0.75" in notes[0], notes
