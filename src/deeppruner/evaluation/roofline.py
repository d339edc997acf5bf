"""How close to the machine: this CPU's measured peaks and each stage's achieved FLOP/s.

:func:`measure_peaks` times, with the benchmark's thread count, the operations that bound
what the networks can reach: a large square matrix product (``torch.mm``) in float32 and in
bfloat16 (AMX / AVX512-BF16 where the CPU has them) and a large 3x3 convolution in bfloat16
(and float32), channels-last, through oneDNN as the optimised models run theirs.  The
best of ``repeat`` runs is kept: a peak, not a typical value, on a shared machine.

:func:`count_stage_flops` counts the floating-point operations of every stage of a forward
pass with :class:`torch.utils.flop_counter.FlopCounterMode` (convolutions, transposed
convolutions and matrix products, from their shapes: 2 per multiply-add) inside the model's
stage hooks.  It counts the *plain* network's operations: the optimised models execute
fewer in places (a factored first 3D convolution, see :mod:`deeppruner.inference.optimize`),
so "achieved" is model FLOPs per second, the useful work rate.  Element-wise work, pooling,
softmax and gathers are not counted; stages made of them (PatchMatch) are memory-bound and
show a fraction near zero.
"""

from __future__ import annotations

import contextlib
import time
from collections import defaultdict
from typing import Any, Iterator

import torch


def _best_rate(fn: Any, flops: float, repeat: int) -> float:
    fn()  # warm up (oneDNN primitive creation, page faults)
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return flops / best


def measure_peaks(threads: int = 2, gemm_size: int = 2048, repeat: int = 5,
                  conv_shape: tuple[int, int, int, int] = (1, 256, 96, 320)) -> dict[str, float]:
    """Peak FLOP/s of this CPU with ``threads`` threads: GEMM and 3x3 convolution, fp32 and bf16.

    Keys: ``gemm_fp32``, ``gemm_bf16``, ``conv3x3_fp32``, ``conv3x3_bf16`` (FLOP/s; bf16 ones
    only where the CPU supports bfloat16 through oneDNN).  ``conv_shape`` is (N, C, H, W) of
    a C -> C 3x3 convolution, padding 1, channels-last.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    peaks: dict[str, float] = {}
    dtypes = [("fp32", torch.float32)]
    if torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported():
        dtypes.append(("bf16", torch.bfloat16))
    try:
        with torch.inference_mode():
            n = gemm_size
            for name, dtype in dtypes:
                a = torch.randn(n, n).to(dtype)
                b = torch.randn(n, n).to(dtype)
                peaks[f"gemm_{name}"] = _best_rate(lambda: torch.mm(a, b), 2.0 * n ** 3, repeat)
            bn, c, h, w = conv_shape
            for name, dtype in dtypes:
                x = torch.randn(bn, c, h, w).to(dtype).contiguous(memory_format=torch.channels_last)
                weight = torch.randn(c, c, 3, 3).to(dtype).contiguous(memory_format=torch.channels_last)
                flops = 2.0 * bn * c * h * w * c * 9
                peaks[f"conv3x3_{name}"] = _best_rate(
                    lambda: torch.nn.functional.conv2d(x, weight, padding=1), flops, repeat)
    finally:
        torch.set_num_threads(before)
    return peaks


class StageFlops:
    """Stage hook that counts each stage's FLOPs (``flops[name]``, summed over passes)."""

    def __init__(self) -> None:
        self.flops: dict[str, int] = defaultdict(int)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Count the floating-point operations run inside the block under ``name``."""
        from torch.utils.flop_counter import FlopCounterMode

        counter = FlopCounterMode(display=False)
        with counter:
            yield
        self.flops[name] += int(counter.get_total_flops())


def count_stage_flops(model: Any, left: torch.Tensor, right: torch.Tensor) -> dict[str, int]:
    """FLOPs of each stage of one ``model(left, right)`` pass (see the module docstring)."""
    counter = StageFlops()
    handle = model.register_stage_hook(counter.stage)
    try:
        with torch.inference_mode():
            model(left, right)
    finally:
        handle.remove()
    return dict(counter.flops)


def roofline_rows(result: dict[str, Any], peaks: dict[str, float]) -> list[dict[str, Any]]:
    """Per stage of one benchmark result: GFLOP, achieved GFLOP/s and fractions of the peaks.

    The peaks compared are those of the result's precision (bf16 or fp32; plain: fp32).
    """
    spec = result["spec"]
    kind = "bf16" if spec.get("precision") == "bf16" and not spec.get("plain") else "fp32"
    gemm, conv = peaks.get(f"gemm_{kind}"), peaks.get(f"conv3x3_{kind}")
    rows = []
    flops = result.get("stage_flops", {})
    stages = dict(result["stages_s"])
    stages["total"] = result["median_s"]
    flops = dict(flops, total=sum(flops.values()))
    for name, seconds in stages.items():
        if name not in flops or seconds <= 0:
            continue
        rate = flops[name] / seconds
        rows.append({"stage": name, "gflop": flops[name] / 1e9, "seconds": seconds, "gflops": rate / 1e9,
                     "of_gemm_peak": rate / gemm if gemm else None,
                     "of_conv_peak": rate / conv if conv else None, "peak_kind": kind})
    return rows


def format_peaks(peaks: dict[str, float]) -> str:
    """One line of the machine's measured peaks, in GFLOP/s."""
    return ", ".join(f"{k} {v / 1e9:.0f} GFLOP/s" for k, v in peaks.items())


def format_roofline(results: list[dict[str, Any]], peaks: dict[str, float]) -> str:
    """Plain-text roofline table of every result that has stage FLOPs."""
    lines = [f"{'measurement':<30} {'stage':<20} {'GFLOP':>8} {'ms':>8} {'GFLOP/s':>8} "
             f"{'/gemm':>6} {'/conv':>6}"]
    for r in results:
        for row in roofline_rows(r, peaks):
            g = f"{row['of_gemm_peak']:.0%}" if row["of_gemm_peak"] is not None else "-"
            c = f"{row['of_conv_peak']:.0%}" if row["of_conv_peak"] is not None else "-"
            lines.append(f"{r['label']:<30} {row['stage']:<20} {row['gflop']:>8.1f} "
                         f"{1000 * row['seconds']:>8.1f} {row['gflops']:>8.1f} {g:>6} {c:>6}")
    return "\n".join(lines)
