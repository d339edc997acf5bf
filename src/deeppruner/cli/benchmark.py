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
    p.add_argument("--model", default=DEFAULT_PRESET, metavar="PRESET",
                   help=f"preset, or psmnet (default: {DEFAULT_PRESET})")
    p.add_argument("--compare", action="append", default=[], metavar="PRESET",
                   help="also measure this preset or psmnet (PSMNet, CVPR 2018) in the same interleaved run; "
                        "repeatable, e.g. --compare best-kitti --compare psmnet")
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
                   help="also measure the plain models (the official code's kernels and float order, fp32), "
                        "for the optimised-vs-plain ratios, PSMNet's included")
    p.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"),
                   help="optimised models: convolution precision; auto (default): bf16 on CPUs with "
                        "AVX512-BF16 / AMX, else fp32 (bf16 changes outputs slightly)")
    p.add_argument("--no-channels-last", action="store_true", help="optimised models: keep NCHW layout")
    p.add_argument("--no-baseline", action="store_true", help="skip the full-range baseline(s)")
    p.add_argument("--roofline", action="store_true",
                   help="measure this CPU's GEMM / convolution peaks in the same run and print each "
                        "stage's achieved FLOP/s as a fraction of them")
    p.add_argument("--accuracy", type=int, default=0, metavar="N",
                   help="also score each network with its trained weights on N held-out synthetic pairs "
                        "(256x512, seed 0, version 1); PSMNet needs --psmnet-weights")
    p.add_argument("--psmnet-weights", default=None, metavar="FILE",
                   help="PSMNet weights for --accuracy (e.g. the released psmnet_kitti2015.tar)")
    p.add_argument("--in-process", action="store_true",
                   help="measure in this process (faster start, less exact peak memory)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the results as JSON")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner benchmark``; returns the exit code."""
    from math import lcm

    from ..evaluation.bench import BenchSpec, format_table, run_interleaved, run_isolated, run_spec
    from ..inference.precision import DEFAULT_PRECISION, resolve_precision
    from ..network.psmnet import PSMNetConfig
    from ..io import atomic_write
    from ..network.config import PRESETS, DeepPrunerConfig

    names = list(dict.fromkeys([args.model, *args.compare]))
    for name in names:
        if name not in PRESETS + ("psmnet",):
            raise DeepPrunerInputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}, psmnet")
    if args.repeat < 1 or args.warmup < 0 or args.rounds < 1 or args.threads < 1 or args.accuracy < 0:
        raise DeepPrunerInputError("--repeat, --rounds and --threads must be at least 1, --warmup and "
                                   "--accuracy at least 0")
    for name in ("height", "width"):
        if getattr(args, name) < 1:
            raise DeepPrunerInputError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise DeepPrunerInputError("--device cuda: no CUDA device is available")
    if args.json:
        from ..io import check_output_file

        check_output_file(args.json, "--json")  # before the (long) measurements
    precision = resolve_precision(args.precision, args.device)
    configs = {n: PSMNetConfig() if n == "psmnet" else DeepPrunerConfig.preset(n) for n in names}
    m = lcm(*(c.size_multiple for c in configs.values()))
    low = max(c.min_size for c in configs.values())
    height = max(low, -(-args.height // m) * m)
    width = max(low, -(-args.width // m) * m)
    common = dict(height=height, width=width, threads=args.threads, device=args.device, repeat=args.repeat,
                  warmup=args.warmup, precision=precision, channels_last=not args.no_channels_last,
                  roofline=args.roofline)
    specs = []
    for name in names:
        if name == "psmnet":
            specs.append(BenchSpec(preset="psmnet", network="psmnet", plain=args.plain, **common))
            if args.compare_plain and not args.plain:  # the official PSMNet code's float order and kernels
                specs.append(BenchSpec(preset="psmnet", network="psmnet", plain=True, **common))
            continue
        specs.append(BenchSpec(preset=name, network="deeppruner", plain=args.plain, **common))
        if args.compare_plain and not args.plain:
            specs.append(BenchSpec(preset=name, network="deeppruner", plain=True, **common))
        if not args.no_baseline:
            specs.append(BenchSpec(preset=name, network="full-range", plain=args.plain, **common))
    peaks: dict[str, float] = {}
    if args.roofline:
        from ..evaluation.roofline import measure_peaks

        peaks = measure_peaks(args.threads)
    results = run_interleaved(specs, args.rounds, run_spec if args.in_process else run_isolated)
    if args.roofline:  # measured before and after the networks: keep the better of the two
        peaks = {k: max(v, peaks.get(k, 0.0)) for k, v in measure_peaks(args.threads).items()}

    per_network = _ratios(names, results)
    main = per_network[names[0]]
    summary: dict[str, Any] = {"preset": args.model, "compared": names[1:], "input": [height, width],
                               "threads": args.threads, "device": args.device,
                               "precision": precision, "precision_option": args.precision,
                               "default_precision": DEFAULT_PRECISION,
                               **{k: v for k, v in main.items() if k != "label"},
                               "per_network": per_network}
    if peaks:
        summary["peaks_flops"] = peaks
    print(f"deeppruner benchmark: {', '.join(names)}, input {height}x{width} (HxW), {args.threads} thread(s), "
          f"{args.device}, {args.warmup} warm-up + {args.repeat} timed pass(es) x {args.rounds} round(s)")
    print(f"precision: {args.precision} -> {precision} (DEFAULT_PRECISION on this CPU: {DEFAULT_PRECISION})")
    baseline = next((r for r in results if r["spec"]["network"] == "full-range"), None)
    print(format_table(results, baseline))
    if baseline is not None:
        print(f"(ref = {baseline['label']})")
    for ratios in per_network.values():
        cells = [f"{k} {v:.3f}" for k, v in ratios.items() if k != "label"]
        if cells:
            print(f"{ratios['label']}: " + ", ".join(cells))
    if peaks:
        from ..evaluation.roofline import format_peaks, format_roofline, roofline_rows

        print(f"measured peaks ({args.threads} thread(s), best of 5): {format_peaks(peaks)}")
        print(format_roofline(results, peaks))
        for r in results:
            r["roofline"] = roofline_rows(r, peaks)
    if args.accuracy:
        from ..evaluation.accuracy import held_out_accuracy

        summary["accuracy"] = held_out_accuracy(names, args.accuracy, precision, args.device,
                                                args.psmnet_weights)
        for name, acc in summary["accuracy"].items():
            print(f"accuracy {name} ({acc['weights']}, {precision}, {acc['pairs']} held-out synthetic pairs "
                  f"256x512): EPE {acc['epe']:.3f} px, D1 {acc['d1']:.2f} %")
    if args.json:
        payload = json.dumps({"summary": summary, "results": results}, indent=2)
        with atomic_write(args.json) as tmp:
            tmp.write_text(payload)
        print(f"wrote {args.json}")
    return 0


def _ratios(names: list[str], results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per network: speed-ups over its full-range baseline, its plain path and PSMNet; memory ratio.

    ``speedup_vs_psmnet`` compares with PSMNet measured the way this network is (optimised, or
    plain under ``--plain``); ``speedup_vs_psmnet_plain`` with plain PSMNet, the stand-in for
    the official PSMNet code, when ``--compare-plain`` measured it.
    """
    def find(preset: str, network: str, plain: bool | None = None) -> dict[str, Any] | None:
        for r in results:
            spec = r["spec"]
            if spec["preset"] == preset and spec["network"] == network and plain in (None, spec["plain"]):
                return r
        return None

    psmnet = find("psmnet", "psmnet")  # the first one: measured like the other networks
    psmnet_plain = find("psmnet", "psmnet", True)
    if psmnet_plain is psmnet:
        psmnet_plain = None
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        network = "psmnet" if name == "psmnet" else "deeppruner"
        main = results[[i for i, r in enumerate(results) if r["spec"]["preset"] == name][0]]
        entry: dict[str, Any] = {"label": main["label"]}
        full = find(name, "full-range")
        if full is not None:
            entry["speedup_vs_full_range"] = full["median_s"] / main["median_s"]
            entry["memory_vs_full_range"] = main["peak_memory_mib"] / full["peak_memory_mib"] \
                if full["peak_memory_mib"] > 0 else float("nan")
        plain = find(name, network, True)
        if plain is not None and plain is not main:
            entry["speedup_vs_plain"] = plain["median_s"] / main["median_s"]
        if psmnet is not None and name != "psmnet":
            entry["speedup_vs_psmnet"] = psmnet["median_s"] / main["median_s"]
            entry["memory_vs_psmnet"] = main["peak_memory_mib"] / psmnet["peak_memory_mib"] \
                if psmnet["peak_memory_mib"] > 0 else float("nan")
        if psmnet_plain is not None and name != "psmnet":
            entry["speedup_vs_psmnet_plain"] = psmnet_plain["median_s"] / main["median_s"]
        out[name] = entry
    return out
