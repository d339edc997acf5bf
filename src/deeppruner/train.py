"""Training: the paper's recipe, resumable checkpoints and multi-GPU / multi-node DDP.

Recipe (defaults of :class:`TrainConfig`, paper section 4 and the released training scripts)
-------------------------------------------------------------------------------------------
* Adam, beta = (0.9, 0.999); random 256x512 crops; ImageNet normalisation; the paper's loss
  (``deeppruner.losses``, lambda 0.315, gamma 2.4) over pixels with 0 < d < 192; batch 16.
* ``schedule="sceneflow"``: base lr 1e-3 for 64 epochs.  The paper says the rate is
  "decayed by 0.0003 after every 20 epochs"; we read that literally as a *subtractive* step:
  ``lr = base - 0.3 * base * floor(epoch / 20)`` -> 1e-3, 7e-4, 4e-4, 1e-4, and never below
  ``0.1 * base`` (the last value, which a fourth decrement would otherwise drive negative).
  (The released script uses 1e-3, 7e-4, 3e-4, 1e-4, i.e. a different third step.)
* ``schedule="kitti"`` (fine-tuning): base lr 1e-4, halved (5e-5) after 500 epochs, 1040
  epochs, batch-norm layers in eval mode (frozen running statistics) after 800 epochs.
* Augmentations come from :class:`deeppruner.data.StereoTorchDataset`: random crop,
  asymmetric colour jitter (brightness / contrast / saturation / gamma) and the right-image
  occlusion patch, all on by default (``augment``, ``color_jitter``, ``occlusion_patch``).

Determinism and resuming
------------------------
Every random choice of a sample - its crop and augmentation and the PatchMatch particle noise
the network uses for it - is a pure function of ``(seed, epoch, dataset index)``: the sampler
yields ``(epoch, index)`` keys and :class:`SeededItems` seeds torch's generator per item.  So
the batches do not depend on the number of DataLoader workers, on how a global batch is split
over processes, or on whether the run was interrupted: a checkpoint stores the step, the epoch
and the position inside the epoch, and a resumed run continues with exactly the batches the
uninterrupted run would have seen.  The process RNG states (python, numpy, torch, CUDA) are
stored too, as tensors and plain lists (checkpoints load with ``weights_only=True``).

The loss of a global batch is the mean over all its valid pixels, as with the released
``DataParallel`` training: each process weights its local mean by its share of the valid pixels
(one all-reduce), so DDP over N processes gives the same gradients as one process with the
whole batch (up to float rounding; batch-norm statistics are per process unless
``sync_bn``).

Distributed: launch with ``torchrun``; ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` select DDP
(NCCL on CUDA, gloo on CPU).  ``batch_size`` is per process.  Only rank 0 writes logs and
checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .config import PRESETS, DeepPrunerConfig
from .errors import DeepPrunerInputError
from .inference import make_patch_match_noise
from .losses import LOSSES, compute_loss
from .model import DeepPruner
from .weights import atomic_torch_save, load_weights, read_checkpoint, save_weights

__all__ = ["TrainConfig", "Trainer", "TrainingDiverged", "train", "load_train_config",
           "sceneflow_lr_factor", "kitti_lr_factor", "SeededItems", "EpochSampler",
           "CHECKPOINT_NAME", "FINAL_WEIGHTS_NAME"]

CHECKPOINT_NAME = "last.pt"
FINAL_WEIGHTS_NAME = "model.pt"
LOG_NAME = "log.jsonl"
CHECKPOINT_FORMAT = "deeppruner-train"
SCHEDULES: tuple[str, ...] = ("sceneflow", "kitti")
_SCHEDULE_DEFAULTS = {  # base lr, epochs, epoch after which batch norm is frozen
    "sceneflow": (1e-3, 64, None),
    "kitti": (1e-4, 1040, 800),
}


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint was kept."""


# --------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (the paper's recipe by default).

    ``model`` overrides fields of the ``preset``'s :class:`DeepPrunerConfig` (a plain dict, as
    in a JSON config file).  ``lr``, ``epochs`` and ``freeze_bn_after`` of ``None`` take the
    ``schedule``'s values.  ``max_steps`` stops earlier than ``epochs``.  ``synthetic_*`` only
    apply to ``dataset="synthetic"`` without a ``root`` (pairs generated on the fly).
    """

    preset: str = "best-sceneflow"
    model: Mapping[str, Any] = field(default_factory=dict)
    dataset: str = "sceneflow"
    root: str | None = None
    split: str | None = None
    val_dataset: str | None = None
    val_root: str | None = None
    val_split: str | None = None
    val_limit: int | None = 50
    val_every: int = 0
    out: str = "runs/train"
    schedule: str = "sceneflow"
    epochs: int | None = None
    max_steps: int | None = None
    batch_size: int = 16
    lr: float | None = None
    betas: tuple[float, float] = (0.9, 0.999)
    crop: tuple[int, int] = (256, 512)
    loss: str = "paper"
    max_disp: float = 192.0
    augment: bool = True
    color_jitter: bool = True
    occlusion_patch: bool = True
    freeze_bn: bool = False
    freeze_bn_after: int | None = None
    sync_bn: bool = False
    amp: bool = True
    checkpoint_every: int = 500
    log_every: int = 10
    num_workers: int = 4
    seed: int = 1
    init: str | None = None
    synthetic_count: int = 2000
    synthetic_size: tuple[int, int] = (256, 512)
    synthetic_seed: int = 1

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise DeepPrunerInputError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        if self.schedule not in SCHEDULES:
            raise DeepPrunerInputError(f"unknown schedule {self.schedule!r}; choose one of {', '.join(SCHEDULES)}")
        if self.loss not in LOSSES:
            raise DeepPrunerInputError(f"unknown loss {self.loss!r}; choose one of {', '.join(LOSSES)}")
        for name in ("batch_size", "checkpoint_every", "log_every"):
            if getattr(self, name) <= 0:
                raise DeepPrunerInputError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("epochs", "max_steps"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise DeepPrunerInputError(f"{name} must be positive, got {value}")
        if self.lr is not None and not self.lr > 0:
            raise DeepPrunerInputError(f"lr must be positive, got {self.lr}")
        if self.num_workers < 0:
            raise DeepPrunerInputError(f"num_workers must be >= 0, got {self.num_workers}")
        if len(self.crop) != 2 or min(self.crop) <= 0:
            raise DeepPrunerInputError(f"crop must be two positive sizes (H W), got {self.crop}")
        # Normalise JSON lists to tuples so configs compare equal after a round trip.
        object.__setattr__(self, "crop", tuple(int(v) for v in self.crop))
        object.__setattr__(self, "synthetic_size", tuple(int(v) for v in self.synthetic_size))
        object.__setattr__(self, "betas", tuple(float(v) for v in self.betas))
        object.__setattr__(self, "model", dict(self.model))
        model_config = self.model_config()
        m, lo = model_config.size_multiple, model_config.min_size
        h, w = self.crop
        if h % m or w % m or h < lo or w < lo:
            raise DeepPrunerInputError(
                f"crop {h}x{w} does not fit DeepPruner-{model_config.variant}: H and W must be "
                f"multiples of {m} and at least {lo}")

    def model_config(self) -> DeepPrunerConfig:
        """The network configuration: the preset with ``model`` overrides applied."""
        base = DeepPrunerConfig.preset(self.preset).to_dict()
        extra = dict(self.model)
        if "patch_match" in extra:
            base["patch_match"] = {**base["patch_match"], **dict(extra.pop("patch_match"))}
        try:
            return DeepPrunerConfig.from_dict({**base, **extra})
        except (TypeError, ValueError) as exc:
            raise DeepPrunerInputError(f"model configuration: {exc}") from None

    @property
    def base_lr(self) -> float:
        """The learning rate before the schedule's decay."""
        return self.lr if self.lr is not None else _SCHEDULE_DEFAULTS[self.schedule][0]

    @property
    def total_epochs(self) -> int:
        """Number of epochs (the schedule's default unless ``epochs`` is set)."""
        return self.epochs if self.epochs is not None else _SCHEDULE_DEFAULTS[self.schedule][1]

    @property
    def bn_frozen_after(self) -> int | None:
        """Epoch from which batch norm runs in eval mode (None: never, unless ``freeze_bn``)."""
        if self.freeze_bn_after is not None:
            return self.freeze_bn_after
        return _SCHEDULE_DEFAULTS[self.schedule][2]

    def replace(self, **changes: Any) -> "TrainConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (also what checkpoints store)."""
        d = dataclasses.asdict(self)
        for key in ("crop", "synthetic_size", "betas"):
            d[key] = list(d[key])
        d["model"] = json.loads(json.dumps(dict(self.model)))
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        """Build from a dict of TrainConfig fields and, loose or under ``model``, model fields."""
        own = {f.name for f in dataclasses.fields(cls)}
        model_fields = {f.name for f in dataclasses.fields(DeepPrunerConfig)}
        kwargs: dict[str, Any] = {}
        model = dict(data.get("model") or {})
        for key, value in data.items():
            if key == "model":
                continue
            if key in own:
                kwargs[key] = value
            elif key in model_fields:
                model[key] = value
            else:
                raise DeepPrunerInputError(f"unknown training/model configuration field {key!r}")
        kwargs["model"] = model
        return cls(**kwargs)


def load_train_config(spec: str, **overrides: Any) -> TrainConfig:
    """A :class:`TrainConfig` from a preset name or a JSON file, with ``overrides`` applied.

    A preset name gives the paper's recipe for it (``*-kitti``: the KITTI fine-tuning schedule).
    A JSON file holds TrainConfig fields and/or DeepPrunerConfig fields (``"preset"`` selects the
    base network, default ``best-sceneflow``).  ``None`` overrides are ignored.
    """
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if spec in PRESETS:
        data: dict[str, Any] = {"preset": spec, "schedule": "kitti" if spec.endswith("kitti") else "sceneflow"}
    else:
        path = Path(spec)
        if not path.is_file():
            raise DeepPrunerInputError(f"{spec}: neither a preset ({', '.join(PRESETS)}) nor a JSON config file")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DeepPrunerInputError(f"{path}: not a readable JSON config ({exc})") from None
        if not isinstance(data, dict):
            raise DeepPrunerInputError(f"{path}: a JSON config must be an object of fields")
    try:
        return TrainConfig.from_dict({**data, **overrides})
    except TypeError as exc:
        raise DeepPrunerInputError(f"{spec}: {exc}") from None


def sceneflow_lr_factor(epoch: int) -> float:
    """Multiplier of the base lr in the SceneFlow schedule: 1, 0.7, 0.4, then 0.1 (see module doc)."""
    return max(1.0 - 0.3 * (epoch // 20), 0.1)


def kitti_lr_factor(epoch: int) -> float:
    """Multiplier of the base lr in the KITTI fine-tuning schedule: 1, then 0.5 after 500 epochs."""
    return 1.0 if epoch < 500 else 0.5


_LR_FACTORS: dict[str, Callable[[int], float]] = {"sceneflow": sceneflow_lr_factor, "kitti": kitti_lr_factor}


# --------------------------------------------------------------------------- data

def item_seed(seed: int, epoch: int, index: int) -> int:
    """A 63-bit seed that is a pure function of ``(seed, epoch, index)``."""
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(epoch), int(index)]).generate_state(2, np.uint64)
    return int(state[0] >> np.uint64(1))


class SeededItems(torch.utils.data.Dataset):
    """Items of ``base`` keyed ``(epoch, index)``, with per-item seeded randomness.

    The adapter's crops and augmentations draw from torch's generator, so it is seeded from
    ``(seed, epoch, index)`` around each item (the caller's generator state is restored).  The
    item also gets ``noise``: the PatchMatch particle offsets for its crop (one (K, h, w) tensor
    per PatchMatch call of ``model_config``) and ``index``.
    """

    def __init__(self, base: torch.utils.data.Dataset, seed: int, model_config: DeepPrunerConfig) -> None:
        self.base = base
        self.seed = int(seed)
        self.model_config = model_config

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def __getitem__(self, key: tuple[int, int]) -> dict[str, Any]:
        epoch, index = key
        s = item_seed(self.seed, epoch, index)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(s)
            item = dict(self.base[index])
        h, w = item["left"].shape[-2:]
        noise = make_patch_match_noise(self.model_config, h, w, seed=s ^ 0x5EED)
        item["noise"] = [n[0] for n in noise]
        item["index"] = int(index)
        return item


class EpochSampler(torch.utils.data.Sampler):
    """:class:`DistributedSampler` order, yielding ``(epoch, index)`` keys, resumable mid-epoch.

    ``set_epoch(epoch, start)`` selects the epoch's permutation (seeded by ``seed + epoch``) and
    skips this process's first ``start`` samples (those already trained on).
    """

    def __init__(self, dataset: torch.utils.data.Dataset, world_size: int, rank: int, seed: int,
                 shuffle: bool = True) -> None:
        self.inner = torch.utils.data.distributed.DistributedSampler(
            dataset, num_replicas=world_size, rank=rank, shuffle=shuffle, seed=seed, drop_last=True)
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        """Select the epoch and how many of its samples to skip."""
        self.epoch, self.start = int(epoch), int(start)
        self.inner.set_epoch(self.epoch)

    def __len__(self) -> int:
        return max(len(self.inner) - self.start, 0)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        order = list(iter(self.inner))[self.start:]
        return iter([(self.epoch, int(i)) for i in order])


def _open_reader(name: str, root: str | None, split: str | None, config: TrainConfig, seed_offset: int = 0):
    from .data import open_dataset

    kwargs: dict[str, Any] = {}
    if name == "synthetic" and root is None:
        kwargs = {"count": config.synthetic_count, "size": tuple(config.synthetic_size),
                  "seed": config.synthetic_seed + seed_offset}
    reader = open_dataset(name, root, split, **kwargs)
    if len(reader) == 0:
        raise DeepPrunerInputError(f"{root or name}: no {name} pairs found" + (f" in split {split!r}" if split else ""))
    return reader


# --------------------------------------------------------------------------- process helpers

@dataclass
class _Dist:
    world_size: int = 1
    rank: int = 0
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    initialised_here: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def _setup_distributed(device: str | None) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device is None else str(device).startswith("cuda")
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    info = _Dist(world, rank, local, dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        info.initialised_here = True
    return info


def _all_reduce_sum(tensor: torch.Tensor, d: _Dist) -> torch.Tensor:
    if d.enabled:
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def _rng_state() -> dict[str, Any]:
    # Plain types and tensors only: the checkpoint must load with weights_only=True.
    version, mt, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": {"version": int(version), "state": [int(v) for v in mt], "gauss": gauss},
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def _set_bn_eval(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()


class _Log:
    """Rank-0 sinks: a JSON-lines log (always) and TensorBoard (when the package is installed)."""

    def __init__(self, out: Path, enabled: bool, resume_step: int | None) -> None:
        self.enabled = enabled
        self.path = out / LOG_NAME
        self.writer = None
        self.note: str | None = None
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.exists():
            # Forget what the killed run logged after its last checkpoint: those steps rerun.
            kept = [line for line in self.path.read_text(encoding="utf-8").splitlines()
                    if line.strip() and _json_step(line) <= resume_step]
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
            os.replace(tmp, self.path)
        elif resume_step is None and self.path.exists():
            self.path.unlink()
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            self.note = ("TensorBoard logging off: the 'tensorboard' package is not installed "
                         "(pip install tensorboard); the JSON-lines log is still written")
        else:
            self.writer = SummaryWriter(str(out / "tensorboard"),
                                        purge_step=resume_step + 1 if resume_step is not None else None)

    def record(self, entry: Mapping[str, Any]) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(dict(entry), sort_keys=True) + "\n")
        if self.writer is not None:
            step = int(entry["step"])
            for key, value in entry.items():
                if key not in ("step", "epoch", "kind") and isinstance(value, (int, float)):
                    self.writer.add_scalar(f"{entry.get('kind', 'train')}/{key}", value, step)

    def images(self, step: int, images: Mapping[str, np.ndarray]) -> None:
        if self.enabled and self.writer is not None:
            for key, rgb in images.items():
                self.writer.add_image(key, rgb, step, dataformats="HWC")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _json_step(line: str) -> int:
    try:
        return int(json.loads(line).get("step", 0))
    except (ValueError, AttributeError):
        return 1 << 62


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
        self.dist = _setup_distributed(device)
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
        from .data import StereoTorchDataset
        from .data.base import StereoDataset

        cfg = self.config
        base = self._train_data if self._train_data is not None else _open_reader(cfg.dataset, cfg.root, cfg.split, cfg)
        if isinstance(base, StereoDataset) or not isinstance(base, torch.utils.data.Dataset):
            base = StereoTorchDataset(base, crop_size=tuple(cfg.crop), augment=cfg.augment,
                                      color_jitter=cfg.color_jitter, occlusion_patch=cfg.occlusion_patch,
                                      max_disp=cfg.max_disp)
        self.train_set = SeededItems(base, cfg.seed, self.model_config)
        self.sampler = EpochSampler(self.train_set, self.dist.world_size, self.dist.rank, cfg.seed)
        self.steps_per_epoch = len(self.sampler.inner) // cfg.batch_size
        if self.steps_per_epoch == 0:
            raise DeepPrunerInputError(
                f"training set of {len(self.train_set)} pairs is smaller than one global batch "
                f"({cfg.batch_size} x {self.dist.world_size} processes)")
        if self._val_data is not None:
            self.val_set = self._val_data
        elif cfg.val_dataset is not None:
            # A generated validation set gets a different seed than the training pairs.
            self.val_set = _open_reader(cfg.val_dataset, cfg.val_root, cfg.val_split, cfg, seed_offset=1000)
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
        if cfg.sync_bn and d.enabled:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model.to(d.device)
        device_ids = [d.device.index] if d.device.type == "cuda" else None
        self.ddp = nn.parallel.DistributedDataParallel(self.model, device_ids=device_ids) if d.enabled else self.model
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.base_lr, betas=tuple(cfg.betas))
        factor = _LR_FACTORS[cfg.schedule]
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda e: factor(e))
        self.use_amp = bool(cfg.amp and d.device.type == "cuda")
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)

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
        self.model.load_state_dict(data["state_dict"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.scheduler.load_state_dict(data["scheduler"])
        if data.get("scaler"):
            self.scaler.load_state_dict(data["scaler"])
        self.step, self.epoch, self.epoch_step = int(data["step"]), int(data["epoch"]), int(data["epoch_step"])
        _set_rng_state(data["rng"])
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
            "world_size": self.dist.world_size, "rng": _rng_state(),
        }
        atomic_torch_save(payload, self.checkpoint_path())

    # ----------------------------------------------------------------- steps
    def _set_train_mode(self) -> None:
        self.ddp.train()
        after = self.config.bn_frozen_after
        if self.config.freeze_bn or (after is not None and self.epoch >= after):
            _set_bn_eval(self.ddp)

    def _loader(self) -> torch.utils.data.DataLoader:
        cfg = self.config
        self.sampler.set_epoch(self.epoch, self.epoch_step * cfg.batch_size)
        return torch.utils.data.DataLoader(
            self.train_set, batch_size=cfg.batch_size, sampler=self.sampler, drop_last=True,
            num_workers=cfg.num_workers, pin_memory=self.dist.device.type == "cuda",
            # The items seed themselves; a fixed generator keeps the loader off the global RNG.
            generator=torch.Generator().manual_seed(cfg.seed + self.epoch),
            persistent_workers=False)

    def _train_step(self, batch: Mapping[str, Any]) -> dict[str, float]:
        cfg, d = self.config, self.dist
        dev = d.device
        left = batch["left"].to(dev, non_blocking=True)
        right = batch["right"].to(dev, non_blocking=True)
        target = batch["disparity"].to(dev, non_blocking=True)
        valid = batch["valid"].to(dev, non_blocking=True)
        noise = [n.to(dev, non_blocking=True) for n in batch["noise"]]
        target = torch.where(valid, target, torch.zeros_like(target))
        n_local = ((target > 0) & (target < cfg.max_disp)).sum().to(torch.float64)
        n_global = _all_reduce_sum(n_local.clone(), d)
        autocast = torch.autocast("cuda", dtype=torch.float16) if self.use_amp else nullcontext()
        with autocast:
            out = self.ddp(left, right, patch_match_noise=noise)
        if float(n_local) > 0:
            total, terms = compute_loss(cfg.loss, out, target.float(), cfg.max_disp)
            # Share of this process in the global batch's valid pixels; DDP divides by world size.
            weight = float(n_local) * d.world_size / max(float(n_global), 1.0)
        else:
            total = out.disparity.sum() * 0.0
            terms = {}
            weight = 0.0
        loss = total * weight
        names = sorted(terms)
        stats = torch.tensor([float(total.detach()) * weight / d.world_size]
                             + [float(terms[k].detach()) * weight / d.world_size for k in names],
                             dtype=torch.float64)
        stats = _all_reduce_sum(stats, d)
        if not bool(torch.isfinite(stats).all()):
            raise TrainingDiverged(
                f"loss is {float(stats[0])} at step {self.step + 1} (epoch {self.epoch}); stopped. "
                f"The last good checkpoint is kept: {self.checkpoint_path()}")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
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
        result = {"loss": float(stats[0])}
        result.update({k: float(v) for k, v in zip(names, stats[1:])})
        return result

    # ----------------------------------------------------------------- validation
    @torch.no_grad()
    def validate(self) -> dict[str, float] | None:
        """EPE / D1 over the validation set (split over processes), or None without one."""
        if self.val_set is None:
            return None
        from .metrics import d1, epe
        from .outputs import colorize_disparity, colorize_uncertainty
        from .metrics import error_map_image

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
        sums = _all_reduce_sum(sums, d)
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
        self._build_data()
        self._build_model()
        if self.resume:
            self._load_checkpoint()
        self.log = _Log(self.out, d.is_main, self.step if self.resume else None)
        if self.log.note:
            self._say(self.log.note)
        if d.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n", encoding="utf-8")
        total = self.total_steps()
        self._say(f"training DeepPruner-{self.model_config.variant} ({cfg.preset}) on {len(self.train_set)} pairs: "
                  f"{self.steps_per_epoch} steps/epoch, {total} steps, global batch "
                  f"{cfg.batch_size * d.world_size} on {d.world_size} process(es), device {d.device}, "
                  f"amp {'on' if self.use_amp else 'off'}")
        bar = None
        if self.progress and d.is_main:
            from tqdm import tqdm
            bar = tqdm(total=total, initial=self.step, unit="step", dynamic_ncols=True, file=self.stream)
        pairs = cfg.batch_size * d.world_size
        last_saved = self.step
        try:
            while self.step < total:
                self._set_train_mode()
                tick = time.perf_counter()
                for batch in self._loader():
                    stats = self._train_step(batch)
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
