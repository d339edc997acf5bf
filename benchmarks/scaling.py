"""Time and peak memory against image size: pruned DeepPruner vs the full-range baseline.

Runs Fast and Best (optimised fp32) and their full-range baselines at about 0.25, 0.5, 1 and
2 megapixels, each measurement in a fresh process (deeppruner.evaluation.bench.run_isolated), smallest
sizes first, appending every result to a JSON-lines file as soon as it exists so that an
interrupted run keeps what it measured.  Usage::

    python benchmarks/scaling.py --out benchmarks/results/scaling.jsonl [--max-mp 1] [--threads 2]

then ``python benchmarks/scaling.py --report benchmarks/results/scaling.jsonl`` prints the table
with time and memory per megapixel (constant per-megapixel cost = linear growth).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from deeppruner.evaluation.bench import BenchSpec, run_isolated

# (height, width): multiples of 64 (Fast's size multiple), KITTI-like aspect ratios.
SIZES: tuple[tuple[int, int], ...] = ((256, 1024), (384, 1280), (576, 1792), (832, 2496))
MODELS: tuple[tuple[str, str], ...] = (("fast-kitti", "deeppruner"), ("fast-kitti", "full-range"),
                                       ("best-kitti", "deeppruner"), ("best-kitti", "full-range"))


def measure(out: Path, max_mp: float, threads: int, skip: set[str]) -> None:
    """Run every (size, model) up to ``max_mp`` megapixels, appending results to ``out``."""
    done = set()
    if out.exists():
        done = {json.loads(line)["label"] + str(json.loads(line)["spec"]["height"]) for line in out.read_text().splitlines()}
    for height, width in SIZES:
        mp = height * width / 1e6
        if mp > max_mp:
            print(f"skipping {height}x{width} ({mp:.2f} MP > --max-mp {max_mp})", flush=True)
            continue
        for preset, network in MODELS:
            spec = BenchSpec(preset=preset, network=network, height=height, width=width, threads=threads,
                             repeat=1, warmup=1)
            key = spec.label() + str(height)
            if key in done or f"{preset}:{network}" in skip:
                continue
            print(f"measuring {spec.label()} at {height}x{width} ({mp:.2f} MP)", flush=True)
            try:
                result = run_isolated(spec)
            except RuntimeError as exc:
                print(f"  failed: {exc}", flush=True)
                continue
            result["megapixels"] = mp
            with out.open("a") as f:
                f.write(json.dumps(result) + "\n")
            print(f"  {result['median_s']:.2f} s, {result['peak_memory_mib']:.0f} MiB", flush=True)


def report(path: Path) -> str:
    """Table of the measured results, with cost per megapixel."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    lines = [f"{'model':<36} {'size':>10} {'MP':>5} {'time s':>8} {'s/MP':>7} {'peak MiB':>9} {'MiB/MP':>8}"]
    for r in sorted(rows, key=lambda r: (r["label"], r["megapixels"])):
        spec = r["spec"]
        mp = r["megapixels"]
        lines.append(f"{r['label']:<36} {spec['height']:>4}x{spec['width']:<5} {mp:>5.2f} {r['median_s']:>8.2f} "
                     f"{r['median_s'] / mp:>7.2f} {r['peak_memory_mib']:>9.0f} {r['peak_memory_mib'] / mp:>8.0f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/scaling.jsonl"))
    parser.add_argument("--max-mp", type=float, default=2.1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip", action="append", default=[], metavar="PRESET:NETWORK",
                        help="leave out one model, e.g. best-kitti:full-range (repeatable)")
    parser.add_argument("--report", type=Path, default=None, help="print the table of a results file and exit")
    args = parser.parse_args(argv)
    if args.report:
        print(report(args.report))
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    measure(args.out, args.max_mp, args.threads, set(args.skip))
    print(report(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
