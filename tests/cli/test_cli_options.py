"""Options that used to be accepted without a check: each is one line on stderr and exit code 2.

All of these are refused before a model is loaded or an image is read, so no case writes
anything (``-o`` folders stay absent).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from deeppruner import cli


def _run(capsys: pytest.CaptureFixture[str], *argv: object) -> str:
    """Run the CLI, assert exit code 2 and a single error line; return that line."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize("argv, expected", [
    (["evaluate", "--dataset", "synthetic", "--count", "0"], "--count must be at least 1, got 0"),
    (["evaluate", "--dataset", "synthetic", "--count", "-3"], "--count must be at least 1, got -3"),
    (["evaluate", "--dataset", "synthetic", "--size", "0", "64"], "--size must be positive"),
    (["patchmatch", "a.png", "b.png", "-o", "OUT", "--temperature", "0"],
     "--temperature must be a positive number, got 0"),
    (["patchmatch", "a.png", "b.png", "-o", "OUT", "--temperature", "-5"],
     "--temperature must be a positive number, got -5"),
    (["patchmatch", "a.png", "b.png", "-o", "OUT", "--temperature", "nan"],
     "--temperature must be a positive number, got nan"),
    (["patchmatch", "a.png", "b.png", "-o", "OUT", "--filter-size", "4"],
     "--filter-size must be a positive odd number, got 4"),
    (["benchmark", "--height", "0"], "--height must be at least 1, got 0"),
    (["benchmark", "--height", "-10"], "--height must be at least 1, got -10"),
    (["benchmark", "--width", "0"], "--width must be at least 1, got 0"),
    (["predict", "L.png", "R.png", "--max-disp", "inf"], "--max-disp: must be a positive finite number, got inf"),
    (["predict", "L.png", "R.png", "--max-disp", "nan"], "--max-disp: must be a positive finite number, got nan"),
    (["predict", "L.png", "R.png", "--max-disp", "0"], "--max-disp: must be a positive finite number, got 0"),
    # --onnx alone selects onnxruntime (main's issue-11 default); with --backend torch it would be ignored.
    (["predict", "L.png", "R.png", "--backend", "torch", "--onnx", "m.onnx"],
     "--onnx m.onnx: only used with --backend onnxruntime"),
    (["predict", "L.png", "R.png", "--onnx", "m.onnx", "--precision", "fp32"],
     "--precision: only used with --backend torch"),
    (["predict", "L.png", "R.png", "--model", "m.onnx", "--random-weights"],
     "--random-weights: only used with --backend torch"),
    (["predict", "L.png", "R.png", "--backend", "onnxruntime", "--onnx", "m.onnx", "--model", "fast-kitti"],
     "--model fast-kitti: a preset or PyTorch checkpoint cannot run with --backend onnxruntime"),
    (["predict", "L.png", "R.png", "--backend", "onnxruntime", "--onnx", "m.onnx", "--model", "w.pt"],
     "--model w.pt: a preset or PyTorch checkpoint cannot run with --backend onnxruntime"),
    (["predict", "L.png", "R.png", "--backend", "onnxruntime", "--onnx", "m.onnx", "--precision", "fp32"],
     "--precision: only used with --backend torch"),
    (["predict", "L.png", "R.png", "--backend", "onnxruntime", "--onnx", "m.onnx", "--preset", "fast-kitti"],
     "--preset: only used with --backend torch"),
    (["predict", "L.png", "R.png", "--side-by-side"], "--side-by-side: only used with --video"),
    (["predict", "L.png", "R.png", "--scale", "half"], "--scale: must be 'auto' or a number above 0 and at most 1"),
    (["predict", "L.png", "R.png", "--scale", "1.5"], "--scale: must be above 0 and at most 1, got 1.5"),
    (["evaluate", "--dataset", "synthetic", "--scale", "0"], "--scale: must be above 0 and at most 1, got 0"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_unchecked_options_are_refused(tmp_path, capsys, monkeypatch, argv, expected):
    monkeypatch.chdir(tmp_path)  # relative names: nothing may be created, nothing is found
    err = _run(capsys, *argv)
    command = argv[0]
    assert err.startswith(f"deeppruner {command}: error: "), err
    assert expected in err, err
    assert list(Path(tmp_path).iterdir()) == []


def test_onnx_model_file_is_not_refused_by_the_backend_check():
    """``--model x.onnx`` with onnxruntime is the ONNX file itself, not an ignored option."""
    from deeppruner.cli.predict import check_options

    args = cli.build_parser().parse_args(
        ["predict", "L.png", "R.png", "--backend", "onnxruntime", "--model", "x.onnx"])
    check_options(args)  # no error
    default = cli.build_parser().parse_args(["predict", "L.png", "R.png"])
    check_options(default)
    assert default.precision is None  # so that an explicit --precision can be told apart


def _train_argv(out: Path, *extra: str) -> list[str]:
    return ["train", "--config", "fast-kitti", "--dataset", "synthetic", "--out", str(out),
            "--max-steps", "1", "--crop", "256", "256", "--num-workers", "0", "--quiet", *extra]


def test_train_batch_1_needs_freeze_bn(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    err = _run(capsys, *_train_argv(tmp_path / "run", "--batch-size", "1"))
    assert err.startswith("deeppruner train: error: --batch-size 1:") and "--freeze-bn" in err, err
    assert not (tmp_path / "run").exists()
    # A config file asking for batch 1 is refused the same way.
    cfg = tmp_path / "c.json"
    cfg.write_text('{"preset": "fast-kitti", "batch_size": 1}')
    err = _run(capsys, "train", "--config", cfg, "--dataset", "synthetic", "--out", tmp_path / "run2")
    assert "--freeze-bn" in err
    assert not (tmp_path / "run2").exists()


def test_train_batch_1_is_allowed_with_freeze_bn_or_pooled_sync_bn(monkeypatch):
    from deeppruner.cli.train import check_batch_norm, config_from_args

    parse = cli.build_parser().parse_args
    check_batch_norm(config_from_args(parse(_train_argv(Path("x"), "--batch-size", "1", "--freeze-bn"))))
    check_batch_norm(config_from_args(parse(_train_argv(Path("x"), "--batch-size", "2"))))
    monkeypatch.setenv("WORLD_SIZE", "2")
    check_batch_norm(config_from_args(parse(_train_argv(Path("x"), "--batch-size", "1", "--sync-bn"))))
    monkeypatch.setenv("WORLD_SIZE", "1")
    with pytest.raises(ValueError, match="--freeze-bn"):
        check_batch_norm(config_from_args(parse(_train_argv(Path("x"), "--batch-size", "1", "--sync-bn"))))
