"""torch.compile (inductor, CPU) against our hand-optimised path, in one process.

Usage::

    python benchmarks/compile_bench.py --model fast-kitti [--height 384 --width 1280] [--threads 2]
        [--repeat 3] [--freezing]

Compiles the exact (plain) model with ``torch.compile`` (inductor; ``--freezing`` lets it fold
weights and batch norms as constants; ``--compile-optimised``: our optimised copy instead), times the first call (compilation) and ``--repeat``
calls after it, then the same passes of ``optimize_for_inference(model)`` and of the plain
model, alternating, and prints medians and each path's mean |disparity difference| to plain.
"""

from __future__ import annotations

import statistics
import sys
import time

import torch

from _args import model_parser

from deeppruner import DeepPruner, DeepPrunerConfig
from deeppruner.inference.optimize import optimize_for_inference


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print it."""
    parser = model_parser(__doc__.splitlines()[0])
    parser.add_argument("--freezing", action="store_true")
    parser.add_argument("--compile-optimised", action="store_true",
                        help="compile optimize_for_inference(model) instead of the plain model")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.freezing:
        import torch._inductor.config as inductor_config

        inductor_config.freezing = True
    torch.manual_seed(0)
    plain = DeepPruner(DeepPrunerConfig.preset(args.model)).eval()
    plain.with_execution(reference_kernels=True)
    optimised = optimize_for_inference(plain)
    height, width = plain.padded_size(args.height, args.width)
    gen = torch.Generator().manual_seed(0)
    left, right = (torch.randn(1, 3, height, width, generator=gen) for _ in range(2))
    cfg = plain.config
    noise = [torch.rand(1, cfg.patch_match.sample_count, height // cfg.scale, width // cfg.scale, generator=gen)]
    if cfg.post_crp_sampler == "patch_match":
        noise.append(torch.rand(1, cfg.post_crp_sample_count, height // cfg.scale, width // cfg.scale,
                                generator=gen))
    compiled = torch.compile(optimised if args.compile_optimised else plain)
    with torch.inference_mode():
        start = time.perf_counter()
        first = compiled(left, right, noise).disparity
        print(f"compile + first call: {time.perf_counter() - start:.1f} s", flush=True)
        reference = plain(left, right, noise).disparity
        times: dict[str, list[float]] = {"torch.compile": [], "optimize_for_inference": [], "plain": []}
        outputs = {}
        for _ in range(args.repeat):
            for name, model in (("torch.compile", compiled), ("optimize_for_inference", optimised), ("plain", plain)):
                start = time.perf_counter()
                outputs[name] = model(left, right, noise).disparity
                times[name].append(time.perf_counter() - start)
    print(f"first compiled call vs plain: mean |diff| {(first - reference).abs().mean().item():.5f} px")
    for name, values in times.items():
        diff = (outputs[name] - reference).abs().mean().item()
        print(f"{name:<24} median {statistics.median(values):6.3f} s  (min {min(values):.3f}, max {max(values):.3f})"
              f"  mean |diff| vs plain {diff:.5f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
