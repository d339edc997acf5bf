"""ONNX / TorchScript export reproduces the PyTorch model on the same inputs and noise."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from deeppruner import cli
from deeppruner.network.model import load_model
from deeppruner.inference.export import ExportWrapper, example_inputs, export_torchscript
from deeppruner.inference.filtering import FINAL_MEDIAN, filter_disparity
from deeppruner.inference.planes import refine_with_planes
from deeppruner.network.weights import save_weights

try:
    import onnxruntime  # noqa: F401
    import onnx  # noqa: F401
    HAVE_ORT = True
except ImportError:  # the onnx extra is optional
    HAVE_ORT = False

needs_ort = pytest.mark.skipif(not HAVE_ORT, reason="onnx/onnxruntime not installed "
                               "(pip install 'deeppruner[onnx]')")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Iterator[Path]:
    # fast-sceneflow: its graph has both PatchMatch noise inputs.
    torch.manual_seed(99)
    path = tmp_path_factory.mktemp("export") / "fast_sceneflow.pt"
    save_weights(load_model("fast-sceneflow", weights="random"), path)
    yield path
    shutil.rmtree(path.parent, ignore_errors=True)


@pytest.fixture(scope="module")
def onnx_file(ckpt, tmp_path_factory) -> Iterator[Path]:
    if not HAVE_ORT:
        pytest.skip("onnx/onnxruntime not installed (pip install 'deeppruner[onnx]')")
    path = tmp_path_factory.mktemp("onnx") / "model.onnx"
    assert cli.main(["export", "--model", str(ckpt), "--format", "onnx", "-o", str(path),
                     "--height", "256", "--width", "256"]) == 0
    yield path
    shutil.rmtree(path.parent, ignore_errors=True)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-6))


@needs_ort
def test_onnxruntime_matches_pytorch(ckpt, onnx_file):
    import onnxruntime as ort

    model = load_model("fast-sceneflow", ckpt)
    inputs = example_inputs(model.config, 256, 256, seed=5)
    assert [tuple(t.shape) for t in inputs[2:]] == [(1, 12, 32, 32), (1, 7, 32, 32)]
    with torch.no_grad():
        disp, unc = ExportWrapper(model)(*inputs)
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["left", "right", "noise1", "noise2"]
    got = session.run(None, {i.name: t.numpy() for i, t in zip(session.get_inputs(), inputs)})
    assert _rel(got[0], disp.numpy()) < 1e-4
    assert _rel(got[1], unc.numpy()) < 1e-4


@needs_ort
def test_predict_with_onnxruntime_backend_matches_torch(tmp_path, ckpt, onnx_file, capsys):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (100, 130, 3), dtype=np.uint8)
    Image.fromarray(img[:, 4:]).save(tmp_path / "l.png")
    Image.fromarray(img[:, :-4]).save(tmp_path / "r.png")
    common = [str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--format", "npy", "--quiet"]
    # The networks are compared without the median filter, whose discrete choice turns a 1e-6
    # difference into a neighbour's value now and then.
    assert cli.main(["predict", *common, "-o", str(tmp_path / "ort"), "--backend", "onnxruntime",
                     "--onnx", str(onnx_file), "--filter", "none", "--uncertainty"]) == 0
    # The ONNX graph is traced from the exact kernels, so the PyTorch side runs them too.
    assert cli.main(["predict", *common, "-o", str(tmp_path / "pt"), "--model", str(ckpt),
                     "--precision", "exact", "--filter", "none"]) == 0
    a, b = np.load(tmp_path / "ort" / "l_disp.npy"), np.load(tmp_path / "pt" / "l_disp.npy")
    assert a.shape == (100, 126)
    assert _rel(a, b) < 1e-4
    # By default the ONNX backend's map is median-filtered like the PyTorch one, then goes through
    # the plane stage and its final median.
    assert cli.main(["predict", *common, "-o", str(tmp_path / "ortf"), "--backend", "onnxruntime",
                     "--onnx", str(onnx_file)]) == 0
    median = filter_disparity(a, img[:, 4:], np.load(tmp_path / "ort" / "l_unc.npy"))
    want = filter_disparity(refine_with_planes(median, img[:, 4:])[0], img[:, 4:], None, FINAL_MEDIAN)
    np.testing.assert_array_equal(np.load(tmp_path / "ortf" / "l_disp.npy"), want)

    big = rng.integers(0, 256, (300, 20, 3), dtype=np.uint8)
    Image.fromarray(big).save(tmp_path / "big.png")
    capsys.readouterr()
    assert cli.main(["predict", str(tmp_path / "big.png"), str(tmp_path / "big.png"), "-o",
                     str(tmp_path / "x"), "--backend", "onnxruntime", "--onnx", str(onnx_file)]) == 2
    err = capsys.readouterr().err
    assert "exported model takes at most 256x256" in err and err.count("\n") == 1
    assert cli.main(["predict", *common, "--backend", "onnxruntime", "--onnx",
                     str(tmp_path / "none.onnx")]) == 2
    assert "none.onnx: ONNX file not found" in capsys.readouterr().err


@needs_ort
def test_onnx_file_given_to_model_is_used(tmp_path, onnx_file, capsys):
    """``--model FILE.onnx`` runs that file with onnxruntime, with or without ``--backend``."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    Image.fromarray(img[:, 3:]).save(tmp_path / "l.png")
    Image.fromarray(img[:, :-3]).save(tmp_path / "r.png")
    common = [str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--format", "npy", "--quiet"]
    runs = {"flag": ["--onnx", str(onnx_file)],
            "model": ["--model", str(onnx_file)],
            "model+backend": ["--model", str(onnx_file), "--backend", "onnxruntime"]}
    for name, extra in runs.items():
        assert cli.main(["predict", *common, "-o", str(tmp_path / name), *extra]) == 0, capsys.readouterr().err
    maps = [np.load(tmp_path / name / "l_disp.npy") for name in runs]
    assert all(np.array_equal(maps[0], m) for m in maps[1:])
    capsys.readouterr()
    bad = {"torch": (["--model", str(onnx_file), "--backend", "torch"], "runs with --backend onnxruntime"),
           "two": (["--model", str(onnx_file), "--onnx", str(tmp_path / "other.onnx")], "two different ONNX"),
           "none": (["--backend", "onnxruntime"], "needs an ONNX file, --model FILE.onnx or --onnx FILE"),
           "missing": (["--model", str(tmp_path / "gone.onnx")], "gone.onnx: ONNX file not found")}
    for name, (extra, expected) in bad.items():
        assert cli.main(["predict", *common, "-o", str(tmp_path / f"bad_{name}"), *extra]) == 2, name
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, (name, err)
        assert not (tmp_path / f"bad_{name}").exists()


def test_torchscript_matches_pytorch(tmp_path):
    torch.manual_seed(3)
    model = load_model("fast-kitti")
    path = export_torchscript(model, tmp_path / "m.pt", 256, 256)
    traced = torch.jit.load(str(path))
    inputs = example_inputs(model.config, 256, 256, seed=1)
    assert len(inputs) == 3  # kitti presets: one PatchMatch call, one noise tensor
    with torch.no_grad():
        want = ExportWrapper(model)(*inputs)
        got = traced(*inputs)
    for g, w in zip(got, want):
        assert _rel(g.numpy(), w.numpy()) < 1e-5


def test_export_without_onnx_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import builtins

    real_import = builtins.__import__

    def no_onnx(name, *args, **kwargs):
        if name == "onnx":
            raise ImportError("No module named 'onnx'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnx)
    assert cli.main(["export", "--format", "onnx", "-o", str(tmp_path / "m.onnx"),
                     "--height", "256", "--width", "256"]) == 2
    assert "pip install 'deeppruner[onnx]'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_export_size_is_rounded_up_to_the_network_size():
    from deeppruner.network.config import DeepPrunerConfig
    from deeppruner.inference.export import _check_size

    with pytest.warns(UserWarning, match="rounded up"):
        assert _check_size(DeepPrunerConfig.preset("fast-kitti"), 100, 300) == (256, 320)
    assert _check_size(DeepPrunerConfig.preset("best-kitti"), 384, 1248) == (384, 1248)


@needs_ort
def test_onnx_refuses_images_the_export_would_pad_differently(ckpt, onnx_file):
    """A 256x256 image in a 256x320 export would be padded further and give other maps."""
    from deeppruner.errors import DeepPrunerInputError
    from deeppruner.inference.export import OnnxPredictor
    from deeppruner.inference.predictor import TorchPredictor

    onnx = OnnxPredictor(onnx_file)
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
    right = np.roll(img, -3, axis=1)
    # The padded size matches the export: both backends give the same map.
    want = TorchPredictor(load_model("fast-sceneflow", ckpt)).predict(img, right, seed=2)
    got = onnx.predict(img, right, seed=2)
    assert _rel(got[0], want[0]) < 1e-4 and _rel(got[1], want[1]) < 1e-4
    onnx.check_image_size("small.png", 200, 130)  # pads to 256x256 too
    onnx.height, onnx.width = 256, 320  # as if exported at 256x320
    with pytest.raises(DeepPrunerInputError) as info:
        onnx.predict(img, right)
    assert str(info.value) == ("image: image is 256x256, which the model pads to 256x256, but the ONNX file "
                               "was exported for 320x256 (width x height) and would give other maps; export "
                               "with --height 256 --width 256 or use --backend torch")


@pytest.mark.parametrize("target, expected", [
    ("nodir/x.onnx", "does not exist"),
    (".", "must be a file name, not a folder"),
])
def test_export_output_problems_are_one_line(tmp_path, monkeypatch, capsys, target, expected):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["export", "-o", target, "--height", "256", "--width", "256"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deeppruner export: error: ") and err.count("\n") == 1, err
    assert expected in err
    assert list(tmp_path.iterdir()) == []


def test_export_of_a_preset_without_weights_is_refused(tmp_path, capsys):
    assert cli.main(["export", "--model", "fast-sceneflow", "-o", str(tmp_path / "m.onnx")]) == 2
    assert "fast-sceneflow: no trained weights ship" in capsys.readouterr().err
