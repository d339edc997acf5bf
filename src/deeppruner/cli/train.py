"""``deeppruner train``: train or fine-tune DeepPruner (single process, or DDP under torchrun).

Examples::

    deeppruner train --config best-sceneflow --dataset sceneflow --root /data/sceneflow --out runs/sf
    torchrun --nproc-per-node 8 -m deeppruner train --config fast-kitti --dataset kitti2015 \\
        --root /data/kitti --split combined --init runs/sf/model.pt --out runs/kitti
    deeppruner train --config fast-kitti --dataset synthetic --out runs/syn --max-steps 100
    deeppruner train --config fast-kitti --dataset synthetic --out runs/syn --resume
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING, Any

from ..errors import DeepPrunerInputError

from ..data import DATASETS

if TYPE_CHECKING:  # the training package imports torch: only for the hint
    from ..training.config import TrainConfig


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``train`` and its options."""
    p = subparsers.add_parser(
        "train", help="train or fine-tune a model (resumable; DDP under torchrun)",
        description="Train DeepPruner with the paper's recipe (Adam, 256x512 crops, paper loss, "
                    "SceneFlow or KITTI schedule).  Checkpoints go to OUT/last.pt; --resume "
                    "continues from it with the same batches an uninterrupted run would see.  "
                    "Launch with torchrun for multi-GPU / multi-node DDP.")
    p.add_argument("--config", default="best-sceneflow", metavar="PRESET_OR_FILE",
                   help="network preset (best-kitti, best-sceneflow, fast-kitti, fast-sceneflow) "
                        "or a JSON file of training / network fields (default: best-sceneflow)")
    p.add_argument("--dataset", default=None, choices=DATASETS,
                   help="training set (default: the config file's, else sceneflow)")
    p.add_argument("--root", default=None, metavar="DIR", help="training set folder")
    p.add_argument("--split", default=None, metavar="NAME", help="training split (reader specific)")
    p.add_argument("--val-dataset", default=None, choices=DATASETS, help="validation set")
    p.add_argument("--val-root", default=None, metavar="DIR", help="validation set folder")
    p.add_argument("--val-split", default=None, metavar="NAME", help="validation split")
    p.add_argument("--val-limit", type=int, default=None, metavar="N",
                   help="validate on the first N pairs (default 50)")
    p.add_argument("--val-every", type=int, default=None, metavar="STEPS",
                   help="validate every STEPS steps (default: only at the end)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder for checkpoints and logs (default: the config file's, else runs/train)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N", help="stop after N optimiser steps")
    p.add_argument("--epochs", type=int, default=None, metavar="E",
                   help="epochs (default: 64 for the SceneFlow schedule, 1040 for KITTI)")
    p.add_argument("--batch-size", type=int, default=None, metavar="B",
                   help="pairs per process (default 16; fast-kitti: 64, the paper's)")
    p.add_argument("--accumulate", type=int, default=None, metavar="N",
                   help="sum the gradients of N batches into each optimiser step (a global batch N times "
                        "larger at the memory of one; default 1)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="start from these weights (official or our checkpoint)")
    p.add_argument("--init-features", default=None, metavar="PSMNET_CKPT",
                   help="copy a PSMNet checkpoint's feature extractor in (e.g. the released KITTI-2015 weights)")
    p.add_argument("--freeze-features", action="store_true",
                   help="keep the feature extractor fixed (no gradients, batch norm in eval mode)")
    p.add_argument("--freeze-feature-bn", action="store_true",
                   help="keep the feature extractor's batch-norm statistics fixed (eval mode)")
    p.add_argument("--bf16", action="store_true",
                   help="bfloat16 autocast on the CPU (AVX512-BF16 / AMX); disparities and loss stay float32")
    p.add_argument("--lr", type=float, default=None, help="base learning rate (default: the schedule's)")
    p.add_argument("--crop", type=int, nargs=2, default=None, metavar=("H", "W"),
                   help="random crop size (default 256 512)")
    p.add_argument("--loss", default=None, choices=("paper", "quantile"), help="loss (default: paper)")
    p.add_argument("--schedule", default=None, choices=("sceneflow", "kitti"),
                   help="learning-rate schedule (default: kitti for *-kitti presets, else sceneflow)")
    p.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                   help="write OUT/last.pt every N steps (default 500)")
    p.add_argument("--snapshot-every", type=int, default=None, metavar="N",
                   help="keep the weights of every N steps as OUT/snapshots/step_N.pt (for deeppruner average)")
    p.add_argument("--log-every", type=int, default=None, metavar="N", help="log every N steps (default 10)")
    p.add_argument("--num-workers", type=int, default=None, metavar="N", help="DataLoader workers (default 4)")
    p.add_argument("--seed", type=int, default=None, help="seed of data order, crops and noise (default 1)")
    p.add_argument("--synthetic-count", type=int, default=None, metavar="N",
                   help="synthetic without --root: number of generated pairs (default 2000)")
    p.add_argument("--synthetic-size", type=int, nargs="+", default=None, metavar="H W",
                   help="synthetic without --root: generated image size (default 256 512); several "
                        "pairs, e.g. 256 512 256 768: an equal mix of them (list one twice for twice "
                        "its share), each cropped to --crop")
    p.add_argument("--synthetic-seed", type=int, default=None,
                   help="synthetic without --root: generator seed (default 1)")
    p.add_argument("--synthetic-version", type=int, nargs="+", default=None, metavar="V",
                   help="synthetic without --root: generator version (default: the latest); several, "
                        "e.g. 1 2: an equal mix of them")
    p.add_argument("--synthetic-textures", nargs="+", default=None, metavar="SOURCE",
                   help="synthetic without --root (version 2): photo sources, e.g. matplotlib skimage")
    p.add_argument("--synthetic-texture-dir", action="append", default=None, metavar="DIR",
                   help="synthetic without --root (version 2): a folder of photographs to use as textures "
                        "(repeatable)")
    p.add_argument("--synthetic-option", action="append", default=None, metavar="KEY=VALUE",
                   help="synthetic without --root: set a generator field, e.g. thin_structures=false or "
                        "blur_sigma=0 (repeatable; for ablations)")
    p.add_argument("--color-jitter", action="store_true",
                   help="asymmetric colour jitter (not in the paper's recipe; off by default)")
    p.add_argument("--occlusion-patch", action="store_true",
                   help="right-image occlusion patches (not in the paper's recipe; off by default)")
    p.add_argument("--no-augment", action="store_true",
                   help="switch colour jitter and occlusion patches off, even if a config file asks")
    p.add_argument("--freeze-bn", action="store_true", help="batch norm in eval mode throughout")
    p.add_argument("--sync-bn", action="store_true", help="SyncBatchNorm across processes (DDP)")
    p.add_argument("--no-amp", action="store_true", help="no mixed precision on CUDA")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _size_pairs(values: list[int]) -> tuple[tuple[int, int], ...]:
    """``--synthetic-size`` values as (H, W) pairs; an odd count is a one-line error."""
    if len(values) % 2:
        raise DeepPrunerInputError(f"--synthetic-size takes pairs of H W, got {len(values)} numbers")
    return tuple((values[i], values[i + 1]) for i in range(0, len(values), 2))


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`~deeppruner.training.config.TrainConfig` that the parsed arguments describe."""
    from ..data.synthetic import parse_options
    from ..training.config import load_train_config

    overrides: dict[str, Any] = {
        "dataset": args.dataset, "root": args.root, "split": args.split,
        "val_dataset": args.val_dataset, "val_root": args.val_root, "val_split": args.val_split,
        "val_limit": args.val_limit, "val_every": args.val_every, "out": args.out,
        "max_steps": args.max_steps, "epochs": args.epochs, "batch_size": args.batch_size,
        "accumulate": args.accumulate,
        "init": args.init, "init_features": args.init_features, "lr": args.lr, "crop": tuple(args.crop) if args.crop else None,
        "loss": args.loss, "schedule": args.schedule, "checkpoint_every": args.checkpoint_every,
        "snapshot_every": args.snapshot_every, "log_every": args.log_every, "num_workers": args.num_workers, "seed": args.seed,
        "synthetic_count": args.synthetic_count,
        "synthetic_size": _size_pairs(args.synthetic_size) if args.synthetic_size else None,
        "synthetic_seed": args.synthetic_seed, "synthetic_version": args.synthetic_version,
        "synthetic_textures": tuple(args.synthetic_textures) if args.synthetic_textures else None,
        "synthetic_texture_dirs": tuple(args.synthetic_texture_dir) if args.synthetic_texture_dir else None,
        "synthetic_options": parse_options(args.synthetic_option) if args.synthetic_option else None,
    }
    if args.no_augment:
        overrides["augment"] = False
    if args.color_jitter:
        overrides["color_jitter"] = True
    if args.occlusion_patch:
        overrides["occlusion_patch"] = True
    if args.freeze_bn:
        overrides["freeze_bn"] = True
    for flag in ("freeze_features", "freeze_feature_bn", "bf16"):
        if getattr(args, flag):
            overrides[flag] = True
    if args.sync_bn:
        overrides["sync_bn"] = True
    if args.no_amp:
        overrides["amp"] = False
    return load_train_config(args.config, **overrides)


def check_batch_norm(config: Any) -> None:
    """Refuse batch 1 with training-mode batch norm (its statistics of one sample are noise).

    SyncBatchNorm across several processes pools the statistics, so it is allowed there.
    """
    pooled = config.sync_bn and int(os.environ.get("WORLD_SIZE", "1")) > 1
    if config.batch_size == 1 and not config.freeze_bn and not pooled:
        raise DeepPrunerInputError(
            "--batch-size 1: batch norm would train on one sample per process; add --freeze-bn "
            "(batch norm in eval mode, as for fine-tuning) or use a batch of at least 2")


def run(args: argparse.Namespace) -> int:
    """Build the config, train, print a one-line summary; 3 if the loss diverged."""
    import torch

    from ..training.config import TrainingDiverged
    from ..training.trainer import train

    if args.threads is not None:
        if args.threads <= 0:
            raise DeepPrunerInputError(f"--threads must be positive, got {args.threads}")
        torch.set_num_threads(args.threads)
    config = config_from_args(args)
    check_batch_norm(config)
    from ..io import check_output_dir
    from ..network.devices import check_device

    if args.device is not None:
        check_device(args.device)
    check_output_dir(config.out, "--out")
    try:
        summary = train(config, resume=args.resume, progress=not args.quiet, device=args.device)
    except TrainingDiverged as exc:
        print(f"deeppruner train: {exc}", file=sys.stderr)
        return 3
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"trained {summary['steps']} steps; checkpoint {summary['checkpoint']}, weights {summary['weights']}")
    return 0
