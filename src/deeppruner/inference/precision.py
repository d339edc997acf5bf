"""``--precision``: which model to run for ``auto``, ``exact``, ``fp32`` or ``bf16``.

``auto`` (the default of ``predict``, ``evaluate``, ``demo`` and ``benchmark``) is resolved by
:func:`resolve_precision`: ``bf16`` on a CPU with native bfloat16 arithmetic (AVX512-BF16 or
AMX: ``/proc/cpuinfo`` flags ``avx512_bf16`` / ``amx_bf16``, and oneDNN's own check
``torch.ops.mkldnn._is_mkldnn_bf16_supported()``), ``fp32`` everywhere else, CUDA included
(bf16 there only when asked for).  :data:`DEFAULT_PRECISION` is ``"auto"`` resolved for the
CPU once, when this module is imported: ``"bf16"`` or ``"fp32"``.  The bf16 outputs' distance
from fp32 on the embedded model is bounded by tests/inference/test_precision.py (measured
values in benchmarks/NOTES.md).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import torch

from ..errors import DeepPrunerInputError

PRECISIONS = ("auto", "exact", "fp32", "bf16")
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")


def check_precision(precision: str) -> None:
    """Raise a one-line input error unless ``precision`` is one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise DeepPrunerInputError(f"--precision: unknown value {precision!r}; choose one of {', '.join(PRECISIONS)}")


def cpu_flags(path: str = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags from ``/proc/cpuinfo`` (an empty set where it cannot be read)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


@lru_cache(maxsize=None)
def cpu_has_native_bf16() -> bool:
    """True where the CPU computes bfloat16 natively (AVX512-BF16 or AMX) and oneDNN uses it.

    oneDNN's check alone also accepts plain AVX-512 CPUs, where bfloat16 is emulated and slower
    than float32, so the ``/proc/cpuinfo`` flags must say so too (no ``/proc/cpuinfo``: False).
    """
    if not torch.backends.mkldnn.is_available() or not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return False
    return bool(cpu_flags() & set(BF16_CPU_FLAGS))


def resolve_precision(precision: str = "auto", device: str | torch.device = "cpu") -> str:
    """``precision`` with ``auto`` replaced by ``bf16`` or ``fp32`` for ``device`` (see the module)."""
    check_precision(precision)
    if precision != "auto":
        return precision
    on_cpu = torch.device(device).type == "cpu"
    return "bf16" if on_cpu and cpu_has_native_bf16() else "fp32"


DEFAULT_PRECISION: str = resolve_precision("auto")


def apply_precision(model: Any, precision: str) -> Any:
    """The model to run for a ``--precision`` setting (``auto`` first resolved for its device).

    ``"exact"`` is the model itself: the official code's float operations, equal to the
    reference fixtures.  ``"fp32"`` is :func:`deeppruner.optimize.optimize_for_inference`:
    batch norms folded, fused oneDNN convolutions, channels-last, factored cost volumes;
    float32 with a different summation order, so a rounding change can move an integer
    disparity sample by one pixel (measured in benchmarks/NOTES.md).  ``"bf16"`` runs the
    convolutions in bfloat16 (fast on CPUs with AVX512-BF16 or AMX); it changes outputs.
    The returned model's ``precision`` attribute is the resolved setting.
    """
    device = next(model.parameters()).device
    precision = resolve_precision(precision, device)
    if precision == "exact":
        return model
    from .optimize import optimize_for_inference

    on_cpu = device.type == "cpu"
    if precision == "bf16" and on_cpu and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        raise DeepPrunerInputError("--precision bf16: this CPU has no bfloat16 support (needs AVX512-BF16 or AMX); "
                                   "use fp32")
    optimised = optimize_for_inference(model, dtype=torch.bfloat16 if precision == "bf16" else torch.float32)
    optimised.precision = precision
    return optimised
