"""Training engine: learning, DDP equivalence, kill-and-resume, NaN stop, command line.

Everything runs DeepPruner-Fast on 256x256 synthetic pairs with batch norm frozen (batch 1 at
256x256 is too small for training-mode batch norm, and frozen statistics make one process with
the whole batch comparable with DDP).  Subprocesses use one torch thread.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from deeppruner import DeepPruner
from deeppruner.cli import build_parser, main
from deeppruner.data import SyntheticStereo, open_dataset, write_sceneflow_layout
from deeppruner.io import read_pfm, write_pfm
from deeppruner.network.patchmatch import make_patch_match_noise
from deeppruner.network.losses import compute_loss
from deeppruner.training.checkpoints import CHECKPOINT_NAME, FINAL_WEIGHTS_NAME
from deeppruner.training.config import (TrainConfig, TrainingDiverged, kitti_lr_factor, load_train_config,
                                        sceneflow_lr_factor)
from deeppruner.training.trainer import train
from deeppruner.network.weights import load_weights

SIZE = (256, 256)
STEPS = 2


def _base_config(out: Path, **changes) -> TrainConfig:
    fields = dict(preset="fast-kitti", schedule="kitti", dataset="synthetic", out=str(out), lr=1e-3,
                  crop=SIZE, batch_size=1, freeze_bn=True, num_workers=0, checkpoint_every=1, log_every=1,
                  synthetic_count=4, synthetic_size=SIZE, synthetic_seed=3, seed=5, max_steps=STEPS)
    fields.update(changes)
    return TrainConfig(**fields)


def _write_config(path: Path, config: TrainConfig) -> Path:
    path.write_text(json.dumps(config.to_dict()), encoding="utf-8")
    return path


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    src = str(Path(__file__).resolve().parents[2] / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "deeppruner", "train", "--quiet", "--threads", "1", *args]


def _state(path: Path) -> dict[str, torch.Tensor]:
    data = torch.load(path, map_location="cpu", weights_only=True)
    return {k: v.float() for k, v in data["state_dict"].items() if v.is_floating_point()}


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) if a[k].numel() else 0.0 for k in a)


def _losses(run: Path) -> dict[int, float]:
    lines = (run / "log.jsonl").read_text(encoding="utf-8").splitlines()
    return {e["step"]: e["loss"] for e in map(json.loads, lines) if e["kind"] == "train"}


# Share of each training pair's rows without ground truth: all different, so the two DDP
# ranks always hold different numbers of valid pixels and the loss weighting matters.
INVALID_ROWS = (0.1, 0.6, 0.3, 0.8)


def _partly_invalid_pairs(root: Path) -> Path:
    """The synthetic pairs of :func:`_base_config` on disk, top rows of each disparity set to inf."""
    write_sceneflow_layout(root, len(INVALID_ROWS), SIZE, seed=3)
    files = sorted((root / "disparity").rglob("*.pfm"))
    assert len(files) == len(INVALID_ROWS)
    for path, share in zip(files, INVALID_ROWS):
        disp = read_pfm(path)
        disp[: int(share * disp.shape[0])] = np.inf
        write_pfm(path, disp)
    return root


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Iterator[tuple[Path, TrainConfig]]:
    """One process, global batch 2, STEPS steps, one thread (as the subprocesses use)."""
    root = tmp_path_factory.mktemp("reference")
    data = _partly_invalid_pairs(root / "data")
    config = _base_config(root / "run", batch_size=2, root=str(data))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        summary = train(config, progress=False)
    finally:
        torch.set_num_threads(threads)
    assert summary["steps"] == STEPS
    yield root / "run", config
    shutil.rmtree(root, ignore_errors=True)  # ~120 MB of checkpoints: free the disk for the rest


def test_schedules_follow_the_paper() -> None:
    assert [round(sceneflow_lr_factor(e), 6) for e in (0, 19, 20, 40, 60, 80, 200)] == \
        [1.0, 1.0, 0.7, 0.4, 0.1, 0.1, 0.1]
    assert (kitti_lr_factor(499), kitti_lr_factor(500)) == (1.0, 0.5)
    kitti = load_train_config("fast-kitti")
    assert (kitti.schedule, kitti.base_lr, kitti.total_epochs, kitti.bn_frozen_after) == ("kitti", 1e-4, 1040, 800)
    paper = TrainConfig()
    assert (paper.base_lr, paper.betas, paper.crop, paper.loss, paper.max_disp) == \
        (1e-3, (0.9, 0.999), (256, 512), "paper", 192.0)


def test_config_file_round_trip(tmp_path: Path) -> None:
    config = _base_config(tmp_path, model={"hourglass_planes": 8})
    path = _write_config(tmp_path / "c.json", config)
    assert load_train_config(str(path)) == config
    loose = tmp_path / "loose.json"
    loose.write_text(json.dumps({"preset": "fast-kitti", "crop": [256, 512], "hourglass_planes": 8}))
    assert load_train_config(str(loose)).model_config().hourglass_planes == 8
    with pytest.raises(ValueError, match="unknown training/model configuration field"):
        TrainConfig.from_dict({"no_such_field": 1})
    with pytest.raises(ValueError, match="multiples of 64"):
        TrainConfig(preset="fast-kitti", crop=(256, 300))


def test_training_lowers_the_loss_on_a_fixed_batch(reference_run) -> None:
    ref_dir, config = reference_run
    torch.manual_seed(config.seed)
    model = DeepPruner(config.model_config())  # the trainer seeds its initial weights the same way
    sample = SyntheticStereo(count=1, size=SIZE, seed=11)[0]  # a pair the run never saw
    left, right = model.prepare(sample.left), model.prepare(sample.right)
    target = torch.from_numpy(sample.disparity)[None]
    noise = make_patch_match_noise(model.config, *SIZE, seed=0)

    def fixed_batch_loss(net: DeepPruner) -> float:
        net.eval()
        with torch.no_grad():
            return float(compute_loss("paper", net(left, right, patch_match_noise=noise), target)[0])

    before = fixed_batch_loss(model)
    load_weights(model, ref_dir / FINAL_WEIGHTS_NAME)
    after = fixed_batch_loss(model)
    assert after < 0.9 * before, (before, after)


def test_ddp_matches_one_process_with_the_same_global_batch(tmp_path: Path, reference_run) -> None:
    ref_dir, ref_config = reference_run
    config = ref_config.replace(out=str(tmp_path / "ddp"), batch_size=1)
    cfg_file = _write_config(tmp_path / "ddp.json", config)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
           "--master-port", str(port), "-m", "deeppruner", "train", "--quiet", "--threads", "1",
           "--config", str(cfg_file), "--out", config.out]
    result = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    ckpt = torch.load(tmp_path / "ddp" / CHECKPOINT_NAME, map_location="cpu", weights_only=True)
    assert (ckpt["step"], ckpt["world_size"]) == (STEPS, 2)
    _assert_same_training(tmp_path / "ddp", ref_dir, config)


def _assert_same_training(run: Path, ref_dir: Path, config: TrainConfig) -> None:
    """``run`` trained the reference run's weights and losses, to float rounding."""
    torch.manual_seed(config.seed)  # the trainer's seeded initial weights
    start = {k: v.float() for k, v in DeepPruner(config.model_config()).state_dict().items() if v.is_floating_point()}
    got, ref = _state(run / CHECKPOINT_NAME), _state(ref_dir / CHECKPOINT_NAME)
    # Gradients agree to float rounding (~1e-5 relative), but Adam divides each gradient by its
    # own magnitude, so weights whose gradient is ~0 take a rounding-decided step of ~lr either
    # way.  Hence: the total update must agree closely and almost every weight exactly.
    gap = sum(float(((got[k] - ref[k]) ** 2).sum()) for k in ref) ** 0.5
    update = sum(float(((ref[k] - start[k]) ** 2).sum()) for k in ref) ** 0.5
    assert gap < 0.05 * update, (gap, update)
    off = sum(int(((got[k] - ref[k]).abs() > 1e-4).sum()) for k in ref)
    assert off < 0.01 * sum(v.numel() for v in ref.values()), off
    # The ground truth really is partly invalid, differently per pair (what makes the
    # weighting of each part of the batch by its valid pixels matter; equal counts would hide
    # a wrong weighting).
    valid = [float(s.valid.mean()) for s in open_dataset("synthetic", config.root)]
    assert len(set(valid)) == len(valid) and max(valid) < 0.95 and min(valid) < 0.3, valid
    run_losses, ref_losses = _losses(run), _losses(ref_dir)
    assert run_losses.keys() == ref_losses.keys() == set(range(1, STEPS + 1))
    assert abs(run_losses[1] - ref_losses[1]) < 1e-5 * ref_losses[1]  # same weights, same batch
    assert all(abs(run_losses[k] - ref_losses[k]) < 1e-3 * ref_losses[k] for k in ref_losses)


def test_accumulated_batches_train_like_one_batch_of_their_size_and_snapshots_are_kept(tmp_path: Path, reference_run) -> None:
    import shutil

    ref_dir, ref_config = reference_run  # global batch 2 (2 x 1 process)
    config = ref_config.replace(out=str(tmp_path / "acc"), batch_size=1, accumulate=2, snapshot_every=1)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert train(config, progress=False)["steps"] == STEPS
        ckpt = torch.load(tmp_path / "acc" / CHECKPOINT_NAME, map_location="cpu", weights_only=True)
        ref = torch.load(ref_dir / CHECKPOINT_NAME, map_location="cpu", weights_only=True)
        # Steps and the data position count whole global batches, as in the reference run.
        assert [ckpt[k] for k in ("step", "epoch", "epoch_step")] == [ref[k] for k in ("step", "epoch", "epoch_step")]
        _assert_same_training(tmp_path / "acc", ref_dir, config)
        # --snapshot-every 1 kept each step's weights; the last is the checkpoint's.
        snaps = sorted(p.name for p in (tmp_path / "acc" / "snapshots").iterdir())
        assert snaps == [f"step_{i}.pt" for i in range(1, STEPS + 1)], snaps
        assert _max_diff(_state(tmp_path / "acc" / "snapshots" / f"step_{STEPS}.pt"),
                         _state(tmp_path / "acc" / CHECKPOINT_NAME)) == 0.0
        assert _max_diff(_state(tmp_path / "acc" / "snapshots" / "step_1.pt"),
                         _state(tmp_path / "acc" / CHECKPOINT_NAME)) > 0.0
        # The same global batch split another way resumes the reference run.
        run = tmp_path / "resumed"
        run.mkdir()
        shutil.copy(ref_dir / CHECKPOINT_NAME, run / CHECKPOINT_NAME)
        summary = train(config.replace(out=str(run), max_steps=STEPS + 1), resume=True, progress=False)
        assert summary["steps"] == STEPS + 1
    finally:
        torch.set_num_threads(threads)


def test_sigkill_then_resume_reproduces_the_uninterrupted_run(tmp_path: Path, reference_run) -> None:
    ref_dir, ref_config = reference_run
    config = ref_config.replace(out=str(tmp_path / "run"))
    cfg_file = _write_config(tmp_path / "run.json", config)
    ckpt_path = tmp_path / "run" / CHECKPOINT_NAME
    proc = subprocess.Popen(_cli("--config", str(cfg_file)), env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while not ckpt_path.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ckpt_path.exists(), proc.stderr.read().decode() if proc.poll() is not None else "no checkpoint"
        # The kill must land mid-run: a child that already finished would prove nothing.
        assert proc.poll() is None, "the training run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    killed = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    assert 1 <= killed["step"] < STEPS, killed["step"]
    assert isinstance(killed["rng"]["torch"], torch.Tensor)
    assert not (tmp_path / "run" / FINAL_WEIGHTS_NAME).exists()

    result = subprocess.run(_cli("--config", str(cfg_file), "--resume"), env=_env(), capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    resumed = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    assert resumed["step"] == STEPS
    assert _max_diff(_state(ckpt_path), _state(ref_dir / CHECKPOINT_NAME)) < 1e-6
    resumed_losses, ref_losses = _losses(tmp_path / "run"), _losses(ref_dir)
    assert resumed_losses.keys() == ref_losses.keys()
    assert all(abs(resumed_losses[k] - ref_losses[k]) <= 1e-6 * abs(ref_losses[k]) for k in ref_losses)


def test_cli_trains_and_stops_cleanly_on_a_nan_loss(tmp_path: Path, monkeypatch, capsys) -> None:
    from deeppruner.cli.train import config_from_args
    import deeppruner.training.trainer as train_module

    args = build_parser().parse_args(
        ["train", "--config", "fast-kitti", "--dataset", "synthetic", "--out", str(tmp_path / "x"),
         "--max-steps", "1", "--batch-size", "1", "--crop", "256", "256", "--lr", "2e-4", "--loss", "quantile",
         "--schedule", "sceneflow", "--checkpoint-every", "7", "--num-workers", "0", "--seed", "3", "--freeze-bn",
         "--synthetic-count", "2", "--synthetic-size", "256", "256", "--epochs", "9", "--resume"])
    config = config_from_args(args)
    assert (config.crop, config.lr, config.loss, config.checkpoint_every, config.seed, config.freeze_bn,
            config.schedule, config.total_epochs, args.resume) == \
        ((256, 256), 2e-4, "quantile", 7, 3, True, "sceneflow", 9, True)
    assert main(["train", "--config", "nope"]) == 2

    calls = []

    def loss_that_turns_nan(*a, **k):
        total, terms = compute_loss(*a, **k)
        calls.append(1)
        return (total * float("nan"), terms) if len(calls) >= 2 else (total, terms)

    monkeypatch.setattr(train_module, "compute_loss", loss_that_turns_nan)
    run = tmp_path / "run"
    argv = ["train", "--config", "fast-kitti", "--dataset", "synthetic", "--out", str(run), "--max-steps", "3",
            "--batch-size", "1", "--crop", "256", "256", "--freeze-bn", "--num-workers", "0",
            "--checkpoint-every", "1", "--synthetic-count", "2", "--synthetic-size", "256", "256", "--quiet"]
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "loss is nan at step 2" in err and "last good checkpoint is kept" in err, err
    ckpt = torch.load(run / CHECKPOINT_NAME, map_location="cpu", weights_only=True)
    assert ckpt["step"] == 1
    assert all(bool(torch.isfinite(v).all()) for v in ckpt["state_dict"].values() if v.is_floating_point())
    assert not (run / FINAL_WEIGHTS_NAME).exists()
    with pytest.raises(TrainingDiverged, match="loss is nan at step 2"):  # and resuming meets it again
        train(load_train_config("fast-kitti", out=str(run), dataset="synthetic", max_steps=3, batch_size=1,
                                crop=(256, 256), freeze_bn=True, num_workers=0, synthetic_count=2,
                                synthetic_size=(256, 256)), resume=True, progress=False)


# --------------------------------------------------------------------------- issue 16: trust

def test_recipe_defaults_are_the_papers_and_extras_are_opt_in() -> None:
    from deeppruner.cli.train import config_from_args

    paper = TrainConfig()
    assert (paper.augment, paper.color_jitter, paper.occlusion_patch) == (True, False, False)
    assert load_train_config("fast-kitti").batch_size == 64  # the paper's Fast KITTI fine-tuning
    assert load_train_config("best-kitti").batch_size == 16
    assert load_train_config("fast-kitti", batch_size=8).batch_size == 8
    args = build_parser().parse_args(["train", "--config", "fast-kitti", "--color-jitter", "--occlusion-patch"])
    config = config_from_args(args)
    assert (config.color_jitter, config.occlusion_patch) == (True, True)


def test_resume_with_another_global_batch_is_refused(tmp_path: Path, reference_run) -> None:
    """The data position is counted in global batches; world_size is read back, not ignored."""
    import shutil

    from deeppruner.errors import DeepPrunerInputError

    ref_dir, ref_config = reference_run  # global batch 2 (2 x 1 process)
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(ref_dir / CHECKPOINT_NAME, run / CHECKPOINT_NAME)
    config = ref_config.replace(out=str(run), batch_size=1, max_steps=STEPS + 1)
    with pytest.raises(DeepPrunerInputError, match=r"global batch of 2 \(2 x 1 process\(es\)\), this run has 1 "
                                                   r"\(1 x 1 process\(es\)\)"):
        train(config, resume=True, progress=False)
    config = ref_config.replace(out=str(run), batch_size=2, accumulate=2, max_steps=STEPS + 1)
    with pytest.raises(DeepPrunerInputError, match=r"this run has 4 \(2 x 1 process\(es\) x 2 accumulated\)"):
        train(config, resume=True, progress=False)
    assert sorted(p.name for p in run.iterdir()) == [CHECKPOINT_NAME]  # nothing written


def test_a_batch_without_valid_pixels_still_gives_every_parameter_a_gradient(tmp_path: Path) -> None:
    from deeppruner.training.trainer import Trainer

    trainer = Trainer(_base_config(tmp_path / "run"), progress=False)
    trainer._build_data()
    trainer._build_model()
    trainer._set_train_mode()  # frozen batch norm (batch 1)
    batch = torch.utils.data.default_collate([trainer.train_set[(0, 0)]])
    named = trainer._train_step([batch])
    batch["valid"] = torch.zeros_like(batch["valid"])
    stats = trainer._train_step([batch])
    assert stats["loss"] == 0.0
    # The same statistics as a batch with ground truth: DDP processes reduce one length.
    assert sorted(stats) == sorted(named) and len(named) > 1 and not any(stats.values()), stats
    missing = [n for n, p in trainer.model.named_parameters() if p.grad is None]
    assert not missing, missing[:5]


@pytest.mark.parametrize("argv, expected", [
    (["--out", "{file}"], "{file}: --out folder is an existing file"),
    (["--device", "tpu"], "--device tpu: unknown device"),
    (["--device", "cuda"], "--device cuda: CUDA is not available"),
])
def test_train_refuses_bad_outputs_and_devices_in_one_line(tmp_path: Path, capsys, argv, expected) -> None:
    if "cuda" in argv and torch.cuda.is_available():
        pytest.skip("checks the message on machines without CUDA")
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    argv = [a.format(file=a_file) for a in argv]
    base = ["train", "--config", "fast-kitti", "--dataset", "synthetic", "--max-steps", "1", "--quiet",
            "--out", str(tmp_path / "run")]
    assert main(base + argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("deeppruner train: error: ") and err.count("\n") == 1, err
    assert expected.format(file=a_file) in err
    assert not (tmp_path / "run").exists()


def test_synthetic_root_errors_say_what_the_option_means(tmp_path: Path, capsys) -> None:
    """--root / --val-root with the synthetic set: a generated folder, named as the user gave it."""
    empty = tmp_path / "empty"
    empty.mkdir()
    common = ["--config", "fast-kitti", "--max-steps", "1", "--batch-size", "1", "--freeze-bn",
              "--num-workers", "0", "--synthetic-count", "1", "--synthetic-size", "256", "256", "--quiet"]
    cases = [(["--dataset", "synthetic", "--root", str(tmp_path / "nope")],
              f"{tmp_path / 'nope'}: --root folder not found", "--root"),
             (["--dataset", "synthetic", "--root", str(empty)],
              f"{empty}: not a generated synthetic folder", "--root"),
             (["--dataset", "synthetic", "--val-dataset", "synthetic", "--val-root", str(tmp_path / "gone")],
              f"{tmp_path / 'gone'}: --val-root folder not found", "--val-root")]
    for i, (argv, expected, option) in enumerate(cases):
        out = tmp_path / f"run{i}"
        assert main(["train", *common, *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err, err
        assert "write_sceneflow_layout" in err and f"without {option} pairs are generated on the fly" in err, err
        assert "sceneflow dataset root" not in err
        assert not (out / CHECKPOINT_NAME).exists()


def test_synthetic_options_reach_the_generator_and_the_checkpoint_config(tmp_path: Path) -> None:
    """--synthetic-option switches a part of the generator off for an ablation run."""
    import json

    from deeppruner.cli.train import config_from_args
    from deeppruner.errors import DeepPrunerInputError
    from deeppruner.training.feeding import open_reader

    args = build_parser().parse_args(
        ["train", "--config", "fast-kitti", "--dataset", "synthetic", "--synthetic-option", "thin_structures=false",
         "--synthetic-option", "blur_sigma=0"])
    config = config_from_args(args)
    assert config.synthetic_options == {"thin_structures": False, "blur_sigma": 0.0}
    reader = open_reader("synthetic", None, None, config)
    assert (reader.config.thin_structures, reader.config.blur_sigma) == (False, 0.0)
    assert open_reader("synthetic", None, None, TrainConfig()).config.thin_structures is True
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    # A config file's options are kept unless the command line sets the same field.
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"preset": "fast-kitti", "synthetic_options": {"photometric": False, "blur_sigma": 0.5}}))
    merged = load_train_config(str(path), synthetic_options={"blur_sigma": 0.0})
    assert merged.synthetic_options == {"photometric": False, "blur_sigma": 0.0}
    with pytest.raises(DeepPrunerInputError, match="unknown synthetic option 'thin'"):
        TrainConfig(synthetic_options={"thin": False})
    assert main(["train", "--config", "fast-kitti", "--dataset", "synthetic", "--out", str(tmp_path / "r"),
                 "--synthetic-option", "noise_std=loud"]) == 2
    assert not (tmp_path / "r").exists()


def test_several_synthetic_versions_train_on_an_equal_mix() -> None:
    import json

    from deeppruner.cli.train import config_from_args
    from deeppruner.errors import DeepPrunerInputError
    from deeppruner.training.feeding import open_reader

    args = build_parser().parse_args(["train", "--config", "fast-kitti", "--dataset", "synthetic",
                                      "--synthetic-version", "1", "2", "--synthetic-count", "5"])
    config = config_from_args(args)
    assert config.synthetic_version == (1, 2)
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    reader = open_reader("synthetic", None, None, config)
    assert [len(p) for p in reader.parts] == [3, 2] and len(reader) == 5
    assert [p.config.version for p in reader.parts] == [1, 2]
    one = open_reader("synthetic", None, None, config.replace(synthetic_version=1))
    assert np.array_equal(reader[0].left, one[0].left)  # the v1 part is the v1-only data
    assert reader[0].name.startswith("v1/") and reader[4].name.startswith("v2/")
    assert config_from_args(build_parser().parse_args(
        ["train", "--config", "fast-kitti", "--synthetic-version", "2"])).synthetic_version == 2
    assert TrainConfig(synthetic_version=[2]).synthetic_version == 2
    for bad, message in [((1, 1), "lists a version twice"), ((1, 3), "version 3 does not exist"),
                         ("2", "a version number or a list")]:
        with pytest.raises(DeepPrunerInputError, match=message):
            TrainConfig(synthetic_version=bad)


def test_several_synthetic_sizes_train_on_an_equal_mix(tmp_path) -> None:
    import json

    from deeppruner.cli.train import config_from_args
    from deeppruner.errors import DeepPrunerInputError
    from deeppruner.training.feeding import SIZE_PART_SEED_STEP, open_reader

    args = build_parser().parse_args(["train", "--config", "fast-kitti", "--dataset", "synthetic",
                                      "--synthetic-size", "256", "512", "256", "512", "256", "768",
                                      "--synthetic-version", "1", "2", "--synthetic-count", "7"])
    config = config_from_args(args)
    assert config.synthetic_size == ((256, 512), (256, 512), (256, 768))
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    reader = open_reader("synthetic", None, None, config)
    assert [len(p) for p in reader.parts] == [3, 2, 2] and len(reader) == 7
    assert [p.name for p in reader.parts] == ["s0-256x512", "s1-256x512", "s2-256x768"]
    assert reader[6].left.shape[:2] == (256, 768) and reader[0].left.shape[:2] == (256, 512)
    # Part 0 is the one-size data; the repeated size draws other scenes from its own seed.
    alone = open_reader("synthetic", None, None, config.replace(synthetic_size=(256, 512), synthetic_count=3))
    assert np.array_equal(reader[0].left, alone[0].left)
    assert not np.array_equal(reader[3].left, reader[0].left)
    shifted = open_reader("synthetic", None, None, config.replace(
        synthetic_size=(256, 512), synthetic_count=2, synthetic_seed=config.synthetic_seed + SIZE_PART_SEED_STEP))
    assert np.array_equal(reader[3].left, shifted[0].left)
    # The validation reader's offset moves every part's seed alike.
    val = open_reader("synthetic", None, None, config, seed_offset=1000)
    assert not np.array_equal(val[0].left, reader[0].left)
    one = config_from_args(build_parser().parse_args(
        ["train", "--config", "fast-kitti", "--synthetic-size", "256", "768"]))
    assert one.synthetic_size == (256, 768) and one.to_dict()["synthetic_size"] == [256, 768]
    assert TrainConfig(synthetic_size=[[256, 512]]).synthetic_size == (256, 512)
    for bad in [(256,), (256, 0), ((256, 512), (256,)), "256x512", (256.0, 512)]:
        with pytest.raises(DeepPrunerInputError, match="synthetic_size must be two positive sizes"):
            TrainConfig(synthetic_size=bad)
    assert main(["train", "--config", "fast-kitti", "--dataset", "synthetic", "--out", str(tmp_path / "r"),
                 "--synthetic-size", "256", "512", "256"]) == 2
    assert not (tmp_path / "r").exists()


def test_equal_shares_give_the_remainder_to_the_first_parts():
    from deeppruner.training.feeding import equal_shares

    assert equal_shares(8000, 3) == [2667, 2667, 2666]
    assert equal_shares(10, 4) == [3, 3, 2, 2]
    assert equal_shares(1, 2) == [1, 0] and sum(equal_shares(7919, 6)) == 7919
