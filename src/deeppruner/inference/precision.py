"""``--precision``: which model to run for ``exact``, ``fp32`` or ``bf16``."""

from __future__ import annotations

from typing import Any

from ..errors import DeepPrunerInputError

PRECISIONS = ("exact", "fp32", "bf16")


def check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise DeepPrunerInputError(f"--precision: unknown value {precision!r}; choose one of {', '.join(PRECISIONS)}")


def apply_precision(model: Any, precision: str) -> Any:
    """The model to run for a ``--precision`` setting.

    ``"exact"`` is the model itself: the official code's float operations, equal to the
    reference fixtures.  ``"fp32"`` is :func:`deeppruner.optimize.optimize_for_inference`:
    batch norms folded, fused oneDNN convolutions, channels-last, factored cost volumes;
    float32 with a different summation order, so a rounding change can move an integer
    disparity sample by one pixel (measured in benchmarks/NOTES.md).  ``"bf16"`` runs the
    convolutions in bfloat16 (fast on CPUs with AVX512-BF16 or AMX); it changes outputs.
    """
    check_precision(precision)
    if precision == "exact":
        return model
    import torch

    from .optimize import optimize_for_inference

    on_cpu = next(model.parameters()).device.type == "cpu"
    if precision == "bf16" and on_cpu and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        raise DeepPrunerInputError("--precision bf16: this CPU has no bfloat16 support (needs AVX512-BF16 or AMX); "
                                   "use fp32")
    optimised = optimize_for_inference(model, dtype=torch.bfloat16 if precision == "bf16" else torch.float32)
    optimised.precision = precision
    return optimised
