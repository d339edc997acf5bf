"""``deeppruner benchmark``: time and memory of a preset beside the full-range baseline.

Every measurement runs in a fresh process (clean peak memory), the measurements alternate
round by round (fair ratios on a shared machine), and the table reports the median, the
spread, the peak memory, the ratios to the full-range baseline, and the per-stage breakdown
of the paper's Table 3.  See :mod:`deeppruner.evaluation.bench`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_PRESET


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``benchmark`` and its options."""
    p = subparsers.add_parser(
        "benchmark", help="time a model and the full-range baseline",
        description="Time DeepPruner (random weights: speed does not depend on them) and a PSMNet-style "
                    "full-range baseline built from the same layers, side by side, with a per-stage "
                    "breakdown and peak memory.")
    p.add_argument("--model", default=DEFAULT_PRESET, metavar="PRESET", help=f"preset (default: {DEFAULT_PRESET})")
    p.add_argument("--height", type=int, default=384, help="input height (rounded up to the network size)")
    p.add_argument("--width", type=int, default=1248, help="input width (rounded up to the network size)")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="device (default cpu)")
    p.add_argument("--repeat", type=int, default=3, help="timed forward passes per round (default 3)")
    p.add_argument("--warmup", type=int, default=1, help="untimed forward passes first (default 1)")
    p.add_argument("--rounds", type=int, default=1,
                   help="alternate all measurements this many times, each in a fresh process (default 1)")
    p.add_argument("--plain", action="store_true",
                   help="measure the plain (unoptimised) models with the reference warping kernels")
    p.add_argument("--compare-plain", action="store_true",
                   help="also measure the plain DeepPruner, for the optimised-vs-plain ratio")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16"),
                   help="optimised models: convolution precision (bf16 changes outputs slightly)")
    p.add_argument("--no-channels-last", action="store_true", help="optimised models: keep NCHW layout")
    p.add_argument("--no-baseline", action="store_true", help="skip the full-range baseline")
    p.add_argument("--in-process", action="store_true",
                   help="measure in this process (faster start, less exact peak memory)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the results as JSON")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner benchmark``; returns the exit code."""
    from ..evaluation.bench import BenchSpec, format_table, run_interleaved, run_isolated, run_spec
    from ..io import atomic_write
    from ..network.config import PRESETS, DeepPrunerConfig

    if args.model not in PRESETS:
        raise DeepPrunerInputError(f"unknown preset {args.model!r}; choose one of {', '.join(PRESETS)}")
    if args.repeat < 1 or args.warmup < 0 or args.rounds < 1 or args.threads < 1:
        raise DeepPrunerInputError("--repeat, --rounds and --threads must be at least 1, --warmup at least 0")
    for name in ("height", "width"):
        if getattr(args, name) < 1:
            raise DeepPrunerInputError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise DeepPrunerInputError("--device cuda: no CUDA device is available")
    config = DeepPrunerConfig.preset(args.model)
    height, width = config.padded_size(args.height, args.width)
    common = dict(preset=args.model, height=height, width=width, threads=args.threads, device=args.device,
                  repeat=args.repeat, warmup=args.warmup, precision=args.precision,
                  channels_last=not args.no_channels_last)
    specs = [BenchSpec(network="deeppruner", plain=args.plain, **common)]
    if args.compare_plain and not args.plain:
        specs.append(BenchSpec(network="deeppruner", plain=True, **common))
    if not args.no_baseline:
        specs.append(BenchSpec(network="full-range", plain=args.plain, **common))
    results = run_interleaved(specs, args.rounds, run_spec if args.in_process else run_isolated)

    main = results[0]
    baseline = next((r for r in results if r["spec"]["network"] == "full-range"), None)
    plain = next((r for r in results[1:] if r["spec"]["network"] == "deeppruner"), None)
    summary: dict[str, Any] = {"preset": args.model, "input": [height, width], "threads": args.threads,
                               "device": args.device}
    if baseline is not None:
        summary["speedup_vs_full_range"] = baseline["median_s"] / main["median_s"]
        summary["memory_vs_full_range"] = main["peak_memory_mib"] / baseline["peak_memory_mib"]
    if plain is not None:
        summary["speedup_vs_plain"] = plain["median_s"] / main["median_s"]

    print(f"deeppruner benchmark: {args.model}, input {height}x{width} (HxW), {args.threads} thread(s), "
          f"{args.device}, {args.warmup} warm-up + {args.repeat} timed pass(es) x {args.rounds} round(s)")
    print(format_table(results, baseline))
    if baseline is not None:
        print(f"(ref = {baseline['label']})")
    for key in ("speedup_vs_full_range", "memory_vs_full_range", "speedup_vs_plain"):
        if key in summary:
            print(f"{key}: {summary[key]:.3f}")
    if args.json:
        payload = json.dumps({"summary": summary, "results": results}, indent=2)
        with atomic_write(args.json) as tmp:
            tmp.write_text(payload)
        print(f"wrote {args.json}")
    return 0
