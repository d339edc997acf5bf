"""Distributed set-up: one process per device under ``torchrun``.

The loss of a global batch is the mean over all its valid pixels, as with the released
``DataParallel`` training: each process weights its local mean by its share of the valid pixels
(one all-reduce), so DDP over N processes gives the same gradients as one process with the
whole batch (up to float rounding; batch-norm statistics are per process unless ``sync_bn``).

Launch with ``torchrun``; ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK`` select DDP
(NCCL on CUDA, gloo on CPU).  ``batch_size`` is per process.  Only rank 0 writes logs and
checkpoints.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.distributed as dist

@dataclass
class Dist:
    """Where this process stands in a (possibly single-process) distributed run."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    initialised_here: bool = False

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0, the process that logs and saves."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """Whether there is more than one process to synchronise with."""
        return self.world_size > 1


def setup_distributed(device: str | None) -> Dist:
    """This process's rank, world size and device; ``device`` None means CUDA if available.

    An unknown device (``tpu``) or ``cuda`` without CUDA is a one-line error, never a silent
    fall-back to the CPU.
    """
    if device is not None:
        from ..network.devices import check_device

        check_device(device)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device is None else str(device).startswith("cuda")
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    info = Dist(world, rank, local, dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        info.initialised_here = True
    return info


def all_reduce_sum(tensor: torch.Tensor, d: Dist) -> torch.Tensor:
    """Sum ``tensor`` in place over all processes (a no-op in a single process)."""
    if d.enabled:
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor
