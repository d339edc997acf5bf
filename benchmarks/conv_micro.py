"""Microbenchmarks behind optimisations 12, 14 and 16 of benchmarks/NOTES.md.

* The 32 -> 1 score convolution of the hourglasses: oneDNN vs
  :class:`deeppruner.inference.optimize.SingleOutputConv3d` (one GEMM + shifted adds).
* float32 vs bfloat16 oneDNN convolutions at the shapes of Best at 384x1248.
* PatchMatch's correlation volume (Best level, 49 offsets), exact unfold build vs matrix
  products, on one thread as PatchMatch runs.

Usage: ``python benchmarks/conv_micro.py [--threads 2] [--repeat 5]``.  Times are the mean of
``--repeat`` calls after one warm-up, in milliseconds, all in this process.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Callable

import torch
import torch.nn.functional as F

from deeppruner.inference.optimize import InferenceConv, SingleOutputConv3d
from deeppruner.network.warping import CorrelationVolume

SHAPES = [((2, 128, 96, 312), (128, 128, 3, 3)), ((2, 64, 96, 312), (64, 64, 3, 3)),
          ((1, 33, 14, 96, 312), (64, 33, 3, 3, 3)), ((1, 64, 14, 96, 312), (32, 64, 3, 3, 3)),
          ((1, 16, 14, 96, 312), (32, 16, 3, 3, 3))]


def timed(fn: Callable[[], torch.Tensor], repeat: int) -> float:
    """Mean milliseconds per call after one warm-up call."""
    fn()
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat * 1000


def main(argv: list[str] | None = None) -> int:
    """Print both microbenchmarks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with torch.inference_mode():
        x = torch.randn(1, 32, 14, 96, 312).contiguous(memory_format=torch.channels_last_3d)
        conv = torch.nn.Conv3d(32, 1, 3, padding=1, bias=False)
        onednn = InferenceConv(conv)
        gemm = SingleOutputConv3d(onednn)
        reference = F.conv3d(x.contiguous(), conv.weight, padding=1)
        for name, module in (("oneDNN", onednn), ("GEMM + shifts", gemm)):
            error = (module(x) - reference).abs().max().item()
            print(f"32->1 conv 1x32x14x96x312 {name:<14} {timed(lambda: module(x), args.repeat):7.1f} ms"
                  f"  (max |diff| vs F.conv3d {error:.1e})")
        for shape, wshape in SHAPES:
            layout = torch.channels_last if len(shape) == 4 else torch.channels_last_3d
            conv = (torch.nn.Conv2d if len(shape) == 4 else torch.nn.Conv3d)(wshape[1], wshape[0], 3, padding=1)
            data = torch.randn(shape).contiguous(memory_format=layout)
            times = {}
            for dtype in (torch.float32, torch.bfloat16):
                module = InferenceConv(conv, torch.nn.ReLU(), dtype=dtype)
                inputs = data.to(dtype)
                times[dtype] = timed(lambda: module(inputs), args.repeat)
            print(f"{str(shape):<22} -> {wshape[0]:>3}  fp32 {times[torch.float32]:7.1f} ms  "
                  f"bf16 {times[torch.bfloat16]:7.1f} ms  x{times[torch.float32] / times[torch.bfloat16]:.1f}")
        torch.set_num_threads(1)
        left, right = (torch.randn(1, 32, 96, 312).contiguous(memory_format=torch.channels_last) for _ in range(2))
        for method in ("exact", "matmul"):
            ms = timed(lambda: CorrelationVolume(left, right, 48, method=method).volume, args.repeat)
            print(f"correlation volume 1x32x96x312, 49 offsets, 1 thread, {method:<6} {ms:7.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
