"""Data feeding: per-item seeded randomness and a resumable distributed sampler.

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
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Iterator

import numpy as np
import torch

from ..errors import DeepPrunerInputError
from ..network.config import DeepPrunerConfig
from ..network.patchmatch import make_patch_match_noise
from .config import TrainConfig

if TYPE_CHECKING:
    from ..data.base import StereoDataset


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


def equal_shares(count: int, parts: int) -> list[int]:
    """``count`` split into ``parts`` shares as equal as integers allow, the first ones taking the remainder."""
    return [count // parts + (k < count % parts) for k in range(parts)]


def _mixed_synthetic(versions: tuple[int, ...], split: str | None, kwargs: dict[str, Any]):
    """``kwargs["count"]`` generated pairs shared equally by ``versions`` (the first ones take the remainder).

    Each part is named by its version (``v1/synthetic-1-000000``), and the parts share the seed:
    the versions' generators draw unrelated scenes from the same seed.
    """
    from ..data import open_dataset
    from ..data.base import ConcatDataset

    parts = []
    for version, share in zip(versions, equal_shares(int(kwargs["count"]), len(versions))):
        part = open_dataset("synthetic", None, split, **{**kwargs, "count": share, "version": version})
        part.name = f"v{version}"
        parts.append(part)
    return ConcatDataset(parts, name="synthetic")


def open_reader(name: str, root: str | None, split: str | None, config: TrainConfig, seed_offset: int = 0,
                root_option: str = "--root") -> StereoDataset:
    """The training (or validation) reader; ``root_option`` names the option of ``root`` in errors."""
    generated = name == "synthetic" and root is None
    sizes = config.synthetic_size
    if generated and isinstance(sizes[0], tuple):
        reader = _sized_synthetic(sizes, split, config, seed_offset)
    else:
        reader = _open_one(name, root, split, config, seed_offset, root_option)
    if len(reader) == 0:
        raise DeepPrunerInputError(f"{root or name}: no {name} pairs found" + (f" in split {split!r}" if split else ""))
    return reader


#: Seed step between the parts of a size mix: far above the validation reader's offset (1000), so
#: no part's generator seed equals another part's or a validation part's.
SIZE_PART_SEED_STEP = 100_000


def _sized_synthetic(sizes: tuple[tuple[int, int], ...], split: str | None, config: TrainConfig,
                     seed_offset: int) -> StereoDataset:
    """``config.synthetic_count`` generated pairs shared equally by ``sizes`` (the first take the remainder).

    Part ``k`` is the one-size reader at seed ``synthetic_seed + seed_offset + k * SIZE_PART_SEED_STEP``
    (so part 0 is exactly the data of its size alone), named ``s{k}-{H}x{W}``.
    """
    from ..data.base import ConcatDataset

    parts = []
    for k, (size, share) in enumerate(zip(sizes, equal_shares(int(config.synthetic_count), len(sizes)))):
        one = dataclasses.replace(config, synthetic_size=size, synthetic_count=share)
        part = _open_one("synthetic", None, split, one, seed_offset + k * SIZE_PART_SEED_STEP, "--root")
        part.name = f"s{k}-{size[0]}x{size[1]}"
        parts.append(part)
    return ConcatDataset(parts, name="synthetic")


def _open_one(name: str, root: str | None, split: str | None, config: TrainConfig, seed_offset: int,
              root_option: str) -> StereoDataset:
    """The reader of one dataset, or of generated pairs of one size (one version or a version mix)."""
    from ..data import open_dataset

    kwargs: dict[str, Any] = {}
    generated = name == "synthetic" and root is None
    if generated:
        kwargs = {"count": config.synthetic_count, "size": tuple(config.synthetic_size),
                  "seed": config.synthetic_seed + seed_offset}
        if isinstance(config.synthetic_version, int):
            kwargs["version"] = config.synthetic_version
        if config.synthetic_textures:
            kwargs["texture_sources"] = tuple(config.synthetic_textures)
        if config.synthetic_texture_dirs:
            kwargs["texture_dirs"] = tuple(config.synthetic_texture_dirs)
        kwargs.update(config.synthetic_options)
    if generated and isinstance(config.synthetic_version, tuple):
        reader = _mixed_synthetic(config.synthetic_version, split, kwargs)
    else:
        reader = open_dataset(name, root, split, root_option=root_option, **kwargs)
    return reader
