"""Memory check before inference.

:func:`estimate_memory_bytes` is a rough model of CPU inference memory,
``400 MB + bytes_per_pixel * padded_pixels`` with 1.5 kB/px for Fast and 5 kB/px for Best
(measured peak RSS on CPU, float32, plus a margin).  If this exceeds the memory the system
reports as available (``MemAvailable`` in /proc/meminfo, lowered by a cgroup limit if
one is set), the image is refused with a message giving both numbers; nothing is tiled.
On CUDA the estimate is compared with the device's free memory instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import DeepPrunerInputError
from ..io import PathLike

_BYTES_PER_PIXEL = {"fast": 1500, "best": 5000}
_FIXED_BYTES = 400 * 2 ** 20


def estimate_memory_bytes(config: Any, height: int, width: int) -> int:
    """Rough peak memory of one inference at ``height`` x ``width`` (see the module docstring)."""
    ph, pw = config.padded_size(height, width)
    return _FIXED_BYTES + _BYTES_PER_PIXEL.get(config.variant, 5000) * ph * pw


def available_memory_bytes(device: str = "cpu") -> int | None:
    """Memory available for inference on ``device`` in bytes, or None if it cannot be told.

    CPU: ``MemAvailable`` from /proc/meminfo, lowered to the cgroup v2 headroom
    (``memory.max - memory.current``) when a limit is set.  CUDA: the device's free memory.
    """
    if str(device).startswith("cuda"):
        import torch

        try:
            return int(torch.cuda.mem_get_info(torch.device(device))[0])
        except Exception:  # noqa: BLE001 - no CUDA: let the caller's device check report it
            return None
    available = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            headroom = int(limit) - used
            available = headroom if available is None else min(available, headroom)
    except (OSError, ValueError):
        pass
    return available


def check_memory(path: PathLike, config: Any, height: int, width: int, device: str = "cpu",
                 available: int | None = None) -> None:
    """Refuse an image whose estimated inference memory exceeds what is available."""
    need = estimate_memory_bytes(config, height, width)
    have = available_memory_bytes(device) if available is None else available
    if have is not None and need > have:
        raise DeepPrunerInputError(
            f"{path}: image of {width}x{height} needs about {need / 2 ** 30:.1f} GiB for inference "
            f"but only {have / 2 ** 30:.1f} GiB is available; downscale it or crop it")


def check_predictor_memory(path: PathLike, predictor: Any, height: int, width: int, device: str = "cpu") -> None:
    """:func:`check_memory` for ``predictor`` on an input of ``height`` x ``width``, counted at the
    size its network runs at (``predictor.network_size``: smaller with ``--scale``; the input's
    own size for a predictor without one)."""
    size = getattr(predictor, "network_size", None)
    h, w = size(height, width) if size is not None else (height, width)
    check_memory(path, predictor.config, h, w, device)
