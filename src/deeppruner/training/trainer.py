"""The training loop: :class:`Trainer` (one process of a run) and :func:`train`.

The recipe is in :mod:`deeppruner.training.config`, the batches in
:mod:`deeppruner.training.feeding`, DDP in :mod:`deeppruner.training.distributed`.
"""

from __future__ import annotations

import json
import random
import sys
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from ..errors import DeepPrunerInputError
from ..io import atomic_write, check_output_dir
from ..network.losses import compute_loss, zero_loss
from ..network.model import DeepPruner
from ..network.patchmatch import make_patch_match_noise
from ..network.weights import atomic_torch_save, load_psmnet_features, load_weights, read_checkpoint, save_weights
from .checkpoints import CHECKPOINT_FORMAT, CHECKPOINT_NAME, FINAL_WEIGHTS_NAME, rng_state, set_rng_state
from .config import LR_FACTORS, TrainConfig, TrainingDiverged
from .distributed import all_reduce_sum, setup_distributed
from .feeding import EpochSampler, SeededItems, open_reader
from .runlog import RunLog

def _set_bn_eval(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()


# --------------------------------------------------------------------------- trainer

class Trainer:
    """One training run (one process of it under DDP); :meth:`fit` trains to the end.

    ``train_data`` / ``val_data`` replace the datasets named in the config: a stereo reader
    (a sequence of :class:`deeppruner.data.StereoSample`) for training is wrapped in the
    augmenting adapter; a torch dataset of adapter-style dict items is used as is.
    ``progress`` shows a tqdm bar on rank 0.
    """

    def __init__(self, config: TrainConfig, resume: bool = False, train_data: Any = None,
                 val_data: Any = None, progress: bool = True, device: str | None = None,
                 stream: Any = None) -> None:
        self.config = config
        self.resume = resume
        self.progress = progress
        self.stream = stream if stream is not None else sys.stderr
        self.dist = setup_distributed(device)
        self.out = Path(config.out)
        self.model_config = config.model_config()
        self._train_data = train_data
        self._val_data = val_data
        self.step = 0
        self.epoch = 0
        self.epoch_step = 0
        self.history: list[dict[str, Any]] = []

    # ----------------------------------------------------------------- set-up
    def _say(self, text: str) -> None:
        if self.dist.is_main:
            print(text, file=self.stream, flush=True)

    def _build_data(self) -> None:
        from ..data import StereoTorchDataset
        from ..data.base import StereoDataset

        cfg = self.config
        base = self._train_data if self._train_data is not None else open_reader(cfg.dataset, cfg.root, cfg.split, cfg)
        if isinstance(base, StereoDataset) or not isinstance(base, torch.utils.data.Dataset):
            base = StereoTorchDataset(base, crop_size=tuple(cfg.crop), augment=cfg.augment,
                                      color_jitter=cfg.color_jitter, occlusion_patch=cfg.occlusion_patch,
                                      max_disp=cfg.max_disp)
        self.train_set = SeededItems(base, cfg.seed, self.model_config)
        self.sampler = EpochSampler(self.train_set, self.dist.world_size, self.dist.rank, cfg.seed)
        self.steps_per_epoch = len(self.sampler.inner) // (cfg.batch_size * cfg.accumulate)
        if self.steps_per_epoch == 0:
            raise DeepPrunerInputError(
                f"training set of {len(self.train_set)} pairs is smaller than one global batch "
                f"({self._batch_text(cfg.batch_size, self.dist.world_size, cfg.accumulate)})")
        if self._val_data is not None:
            self.val_set = self._val_data
        elif cfg.val_dataset is not None:
            # A generated validation set gets a different seed than the training pairs.
            self.val_set = open_reader(cfg.val_dataset, cfg.val_root, cfg.val_split, cfg, seed_offset=1000,
                                       root_option="--val-root")
        else:
            self.val_set = None

    def _build_model(self) -> None:
        cfg, d = self.config, self.dist
        # Seeded initial weights: every process (and every rerun) starts from the same network.
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        model = DeepPruner(self.model_config)
        if cfg.init is not None:
            load_weights(model, cfg.init)
            self._say(f"initialised from {cfg.init}")
        if cfg.init_features is not None:
            count = load_psmnet_features(model, cfg.init_features)
            self._say(f"feature extractor initialised from {cfg.init_features} ({count} tensors)")
        if cfg.freeze_features:
            model.feature_extraction.requires_grad_(False)
        if cfg.sync_bn and d.enabled:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model.to(d.device)
        device_ids = [d.device.index] if d.device.type == "cuda" else None
        self.ddp = nn.parallel.DistributedDataParallel(self.model, device_ids=device_ids) if d.enabled else self.model
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(trainable, lr=cfg.base_lr, betas=tuple(cfg.betas))
        factor = LR_FACTORS[cfg.schedule]
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda e: factor(e))
        self.use_amp = bool(cfg.amp and d.device.type == "cuda")
        if cfg.bf16 and d.device.type != "cpu":
            raise DeepPrunerInputError("bf16 training is for the CPU; on CUDA mixed precision is the amp option")
        if cfg.bf16 and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
            raise DeepPrunerInputError("bf16 training: this CPU has no bfloat16 support (needs AVX512-BF16 or AMX)")
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)

    @staticmethod
    def _batch_text(batch_size: int, world_size: int, accumulate: int) -> str:
        text = f"{batch_size} x {world_size} process(es)"
        return text + (f" x {accumulate} accumulated" if accumulate > 1 else "")

    def snapshot_path(self, step: int) -> Path:
        """Where the weights of ``step`` are kept under ``snapshot_every``."""
        return self.out / "snapshots" / f"step_{step}.pt"

    def checkpoint_path(self) -> Path:
        """Where the resumable checkpoint lives (``<out>/last.pt``)."""
        return self.out / CHECKPOINT_NAME

    def _load_checkpoint(self) -> None:
        path = self.checkpoint_path()
        if not path.is_file():
            self._say(f"--resume: no checkpoint at {path}; starting from scratch")
            self.resume = False
            return
        data = read_checkpoint(path)
        if data.get("format") != CHECKPOINT_FORMAT:
            raise DeepPrunerInputError(f"{path}: not a deeppruner training checkpoint")
        saved = TrainConfig.from_dict(data["train_config"])
        if saved.model_config() != self.model_config:
            raise DeepPrunerInputError(f"{path}: checkpoint was trained with a different network configuration")
        # The data position is counted in global batches: with another global batch size the
        # resumed run would continue at another sample (and see other batches).
        cfg = self.config
        saved_world = int(data.get("world_size", 1))
        saved_global = int(saved.batch_size) * saved_world * saved.accumulate
        global_batch = cfg.batch_size * self.dist.world_size * cfg.accumulate
        if saved_global != global_batch:
            raise DeepPrunerInputError(
                f"{path}: checkpoint was written with a global batch of {saved_global} "
                f"({self._batch_text(saved.batch_size, saved_world, saved.accumulate)}), this run has "
                f"{global_batch} ({self._batch_text(cfg.batch_size, self.dist.world_size, cfg.accumulate)}); "
                "resume with a --batch-size / --accumulate that keeps the global batch "
                "(batch size x processes x accumulated batches) the same")
        self.model.load_state_dict(data["state_dict"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.scheduler.load_state_dict(data["scheduler"])
        if data.get("scaler"):
            self.scaler.load_state_dict(data["scaler"])
        self.step, self.epoch, self.epoch_step = int(data["step"]), int(data["epoch"]), int(data["epoch_step"])
        set_rng_state(data["rng"])
        self._say(f"resumed from {path} at step {self.step} (epoch {self.epoch}, batch {self.epoch_step})")

    def save_checkpoint(self) -> None:
        """Write the resumable checkpoint atomically (rank 0 only)."""
        if not self.dist.is_main:
            return
        payload = {
            "format": CHECKPOINT_FORMAT, "version": 1,
            "config": self.model_config.to_dict(), "train_config": self.config.to_dict(),
            "state_dict": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.use_amp else {},
            "step": self.step, "epoch": self.epoch, "epoch_step": self.epoch_step,
            "world_size": self.dist.world_size, "rng": rng_state(),
        }
        atomic_torch_save(payload, self.checkpoint_path())

    # ----------------------------------------------------------------- steps
    def _set_train_mode(self) -> None:
        self.ddp.train()
        after = self.config.bn_frozen_after
        if self.config.freeze_bn or (after is not None and self.epoch >= after):
            _set_bn_eval(self.ddp)
        elif self.config.freeze_features or self.config.freeze_feature_bn:
            _set_bn_eval(self.model.feature_extraction)

    def _loader(self) -> torch.utils.data.DataLoader:
        cfg = self.config
        self.sampler.set_epoch(self.epoch, self.epoch_step * cfg.batch_size * cfg.accumulate)
        return torch.utils.data.DataLoader(
            self.train_set, batch_size=cfg.batch_size, sampler=self.sampler, drop_last=True,
            num_workers=cfg.num_workers, pin_memory=self.dist.device.type == "cuda",
            # The items seed themselves; a fixed generator keeps the loader off the global RNG.
            generator=torch.Generator().manual_seed(cfg.seed + self.epoch),
            persistent_workers=False)

    def _train_step(self, batches: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        """One optimiser step over ``batches`` (``accumulate`` of them); returns the loss terms.

        Each batch's loss is a mean over its valid pixels; weighting it by its share of the
        valid pixels of all batches on all processes makes the summed gradient that of one
        batch holding them all (DDP then divides by the world size, which the weight undoes).
        """
        cfg, d = self.config, self.dist
        dev = d.device
        moved = []
        for batch in batches:
            target = batch["disparity"].to(dev, non_blocking=True)
            valid = batch["valid"].to(dev, non_blocking=True)
            moved.append({"left": batch["left"].to(dev, non_blocking=True),
                          "right": batch["right"].to(dev, non_blocking=True),
                          "noise": [n.to(dev, non_blocking=True) for n in batch["noise"]],
                          "target": torch.where(valid, target, torch.zeros_like(target))})
        n_local = [float(((m["target"] > 0) & (m["target"] < cfg.max_disp)).sum()) for m in moved]
        n_global = float(all_reduce_sum(torch.tensor(sum(n_local), dtype=torch.float64), d))
        if self.use_amp:
            autocast: Any = torch.autocast("cuda", dtype=torch.float16)
        elif cfg.bf16:
            autocast = torch.autocast("cpu", dtype=torch.bfloat16)
        else:
            autocast = nullcontext()
        self.optimizer.zero_grad(set_to_none=True)
        sums: dict[str, float] = {}
        for i, m in enumerate(moved):
            # DDP reduces gradients once, after the last accumulated batch.
            sync = self.ddp.no_sync() if d.enabled and i < len(moved) - 1 else nullcontext()
            with sync:
                with autocast:
                    out = self.ddp(m["left"], m["right"], patch_match_noise=m["noise"])
                if n_local[i] > 0:
                    with torch.autocast(dev.type, enabled=False):
                        total, terms = compute_loss(cfg.loss, out, m["target"].float(), cfg.max_disp)
                    weight = n_local[i] * d.world_size / max(n_global, 1.0)
                else:
                    # Graph-connected zero: every parameter still gets a (zero) gradient.  The
                    # terms are named all the same (as zeros), so that every process reduces
                    # statistics of one length.
                    total, weight = zero_loss(out), 0.0
                    with torch.no_grad(), torch.autocast(dev.type, enabled=False):
                        _, named = compute_loss(cfg.loss, out, torch.ones_like(m["target"]), cfg.max_disp)
                    terms = {k: torch.zeros(()) for k in named}
                names = sorted(terms)
                part = torch.tensor([float(total.detach()) * weight / d.world_size]
                                    + [float(terms[k].detach()) * weight / d.world_size for k in names],
                                    dtype=torch.float64)
                part = all_reduce_sum(part, d)
                # Checked on the reduced values, before backward: every process stops together
                # and no non-finite value reaches a gradient.
                if not bool(torch.isfinite(part).all()):
                    self.optimizer.zero_grad(set_to_none=True)
                    raise TrainingDiverged(
                        f"loss is {float(part[0])} at step {self.step + 1} (epoch {self.epoch}); stopped. "
                        f"The last good checkpoint is kept: {self.checkpoint_path()}")
                for key, value in zip(["loss", *names], part.tolist()):
                    sums[key] = sums.get(key, 0.0) + value
                self.scaler.scale(total * weight).backward()
        # Without AMP nothing else stops a non-finite gradient from poisoning the weights (the
        # GradScaler skips such steps by itself).  DDP has already averaged the gradients, so
        # every process reaches the same verdict.
        if not self.use_amp and not all(bool(torch.isfinite(p.grad).all())
                                        for p in self.model.parameters() if p.grad is not None):
            self.optimizer.zero_grad(set_to_none=True)
            raise TrainingDiverged(
                f"gradient is not finite at step {self.step + 1} (epoch {self.epoch}); stopped. "
                f"The last good checkpoint is kept: {self.checkpoint_path()}")
        self.scaler.step(self.optimizer)
        self.scaler.update()
        return sums

    # ----------------------------------------------------------------- validation
    @torch.no_grad()
    def validate(self) -> dict[str, float] | None:
        """EPE / D1 over the validation set (split over processes), or None without one."""
        if self.val_set is None:
            return None
        from ..evaluation.metrics import d1, epe
        from ..inference.outputs import colorize_disparity, colorize_uncertainty
        from ..evaluation.metrics import error_map_image

        model, cfg, d = self.model, self.config, self.dist
        n = len(self.val_set) if cfg.val_limit is None else min(cfg.val_limit, len(self.val_set))
        sums = torch.zeros(3, dtype=torch.float64)
        images: dict[str, np.ndarray] = {}
        was_training = model.training
        model.eval()
        try:
            for i in range(d.rank, n, d.world_size):
                sample = self.val_set[i]
                ph, pw = model.padded_size(*sample.left.shape[:2])
                noise = [t.to(d.device) for t in make_patch_match_noise(self.model_config, ph, pw, seed=i)]
                disp, unc = model.predict(sample.left, sample.right, patch_match_noise=noise)
                valid = np.asarray(sample.valid, bool) & np.isfinite(sample.disparity) & \
                    (sample.disparity > 0) & (sample.disparity < cfg.max_disp)
                if not valid.any():
                    continue
                sums += torch.tensor([epe(disp, sample.disparity, valid), d1(disp, sample.disparity, valid), 1.0],
                                     dtype=torch.float64)
                if i == 0:
                    images = {"val/disparity": colorize_disparity(disp, cfg.max_disp),
                              "val/error": error_map_image(disp, sample.disparity, valid),
                              "val/uncertainty": colorize_uncertainty(unc, cfg.max_disp)}
        finally:
            model.train(was_training)
            self._set_train_mode()
        sums = all_reduce_sum(sums, d)
        if sums[2] == 0:
            return None
        metrics = {"epe": float(sums[0] / sums[2]), "d1": float(sums[1] / sums[2]), "pairs": int(sums[2])}
        self.log.images(self.step, images)
        return metrics

    # ----------------------------------------------------------------- loop
    def total_steps(self) -> int:
        """Steps of the whole run: ``max_steps`` or the configured epochs, whichever is fewer."""
        by_epochs = self.steps_per_epoch * self.config.total_epochs
        return min(by_epochs, self.config.max_steps) if self.config.max_steps else by_epochs

    def fit(self) -> dict[str, Any]:
        """Train to the end (resuming if asked); return a summary. Raises TrainingDiverged."""
        cfg, d = self.config, self.dist
        if d.is_main:
            check_output_dir(self.out, "--out")  # before any long work
        self._build_data()
        self._build_model()
        if self.resume:
            self._load_checkpoint()
        self.log = RunLog(self.out, d.is_main, self.step if self.resume else None)
        if self.log.note:
            self._say(self.log.note)
        if d.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            with atomic_write(self.out / "config.json") as tmp:  # disk full: one line, no partial file
                tmp.write_text(json.dumps(cfg.to_dict(), indent=2) + "\n", encoding="utf-8")
        total = self.total_steps()
        self._say(f"training DeepPruner-{self.model_config.variant} ({cfg.preset}) on {len(self.train_set)} pairs: "
                  f"{self.steps_per_epoch} steps/epoch, {total} steps, global batch "
                  f"{cfg.batch_size * d.world_size * cfg.accumulate} "
                  f"({self._batch_text(cfg.batch_size, d.world_size, cfg.accumulate)}), device {d.device}, "
                  f"amp {'on' if self.use_amp else 'off'}")
        bar = None
        if self.progress and d.is_main:
            from tqdm import tqdm
            bar = tqdm(total=total, initial=self.step, unit="step", dynamic_ncols=True, file=self.stream)
        pairs = cfg.batch_size * d.world_size * cfg.accumulate
        last_saved = self.step
        try:
            while self.step < total:
                self._set_train_mode()
                tick = time.perf_counter()
                pending: list[Mapping[str, Any]] = []
                for batch in self._loader():
                    pending.append(batch)
                    if len(pending) < cfg.accumulate:
                        continue
                    stats = self._train_step(pending)
                    pending = []
                    self.step += 1
                    self.epoch_step += 1
                    now = time.perf_counter()
                    rate = pairs / max(now - tick, 1e-9)
                    tick = now
                    entry = {"kind": "train", "step": self.step, "epoch": self.epoch,
                             "lr": self.optimizer.param_groups[0]["lr"], "pairs_per_s": rate, **stats}
                    self.history.append(entry)
                    if self.step % cfg.log_every == 0 or self.step == total:
                        self.log.record(entry)
                    if bar is not None:
                        bar.set_postfix(loss=f"{stats['loss']:.3f}", pairs_s=f"{rate:.2f}", epoch=self.epoch)
                        bar.update(1)
                    epoch_done = self.epoch_step >= self.steps_per_epoch
                    if epoch_done:
                        self.epoch += 1
                        self.epoch_step = 0
                        self.scheduler.step()
                    if cfg.val_every and self.step % cfg.val_every == 0:
                        self._validate_and_log()
                    if self.step % cfg.checkpoint_every == 0 or self.step == total:
                        self.save_checkpoint()
                        last_saved = self.step
                    if cfg.snapshot_every and self.step % cfg.snapshot_every == 0 and d.is_main:
                        save_weights(self.model, self.snapshot_path(self.step), meta={"steps": self.step})
                    if self.step >= total or epoch_done:
                        break
            if not cfg.val_every or self.step % cfg.val_every:
                self._validate_and_log()
            if last_saved != self.step:
                self.save_checkpoint()
            if d.is_main:
                save_weights(self.model, self.out / FINAL_WEIGHTS_NAME,
                             meta={"steps": self.step, "epochs": self.epoch, "train_config": cfg.to_dict()})
        finally:
            if bar is not None:
                bar.close()
            self.log.close()
        return {"steps": self.step, "epoch": self.epoch, "checkpoint": str(self.checkpoint_path()),
                "weights": str(self.out / FINAL_WEIGHTS_NAME),
                "final_loss": self.history[-1]["loss"] if self.history else None}

    def _validate_and_log(self) -> None:
        metrics = self.validate()
        if metrics is not None:
            self.log.record({"kind": "val", "step": self.step, "epoch": self.epoch, **metrics})
            self._say(f"step {self.step}: validation EPE {metrics['epe']:.3f} px, D1 {metrics['d1']:.2f} % "
                      f"({metrics['pairs']} pairs)")

    def close(self) -> None:
        """Leave the process group if this trainer created it."""
        if self.dist.initialised_here and dist.is_initialized():
            dist.destroy_process_group()


def train(config: TrainConfig, resume: bool = False, train_data: Any = None, val_data: Any = None,
          progress: bool = True, device: str | None = None) -> dict[str, Any]:
    """Run (or resume) a training run described by ``config``; returns :meth:`Trainer.fit`'s summary."""
    trainer = Trainer(config, resume=resume, train_data=train_data, val_data=val_data,
                      progress=progress, device=device)
    try:
        return trainer.fit()
    finally:
        trainer.close()
