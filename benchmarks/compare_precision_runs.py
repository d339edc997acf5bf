"""Compare two training runs of the same steps (e.g. bf16 autocast against float32), step by step.

    python benchmarks/compare_precision_runs.py runs/cmp_bf16 runs/cmp_fp32 [-o docs/bf16_vs_fp32.png]

Both runs must log the same steps (``--log-every 1``) from the same initial weights, data and
PatchMatch noise, so that the only difference is the precision.  Prints every loss term per
step, the relative difference of the total loss, and the mean step time of each run; with
``-o`` it also draws the two loss curves.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from plot_training import read_log


def train_entries(run: Path) -> dict[int, dict]:
    """Training log entries of ``run`` by step."""
    return {e["step"]: e for e in read_log(run) if e.get("kind") == "train"}


def main() -> None:
    """Parse arguments, print the comparison and optionally plot it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    parser.add_argument("-o", "--out", type=Path, default=None)
    args = parser.parse_args()
    a, b = train_entries(args.run_a), train_entries(args.run_b)
    steps = sorted(set(a) & set(b))
    if not steps:
        raise SystemExit(f"{args.run_a} and {args.run_b} share no logged training step")
    terms = [k for k in a[steps[0]] if k not in ("kind", "step", "epoch", "lr", "pairs_per_s")]
    print(f"{'step':>5} " + " ".join(f"{t + ' A':>11} {t + ' B':>11}" for t in terms) + f" {'loss B/A-1':>11}")
    rel = []
    for s in steps:
        rel.append(b[s]["loss"] / a[s]["loss"] - 1.0)
        print(f"{s:>5} " + " ".join(f"{a[s][t]:>11.4f} {b[s][t]:>11.4f}" for t in terms) + f" {rel[-1]:>+11.4f}")
    print(f"{len(steps)} steps: mean |loss B/A - 1| {statistics.mean(abs(r) for r in rel):.4f}, "
          f"max {max(abs(r) for r in rel):.4f}; mean loss A {statistics.mean(a[s]['loss'] for s in steps):.3f}, "
          f"B {statistics.mean(b[s]['loss'] for s in steps):.3f}")
    for name, run in (("A", a), ("B", b)):
        rates = [run[s]["pairs_per_s"] for s in steps if run[s].get("pairs_per_s")]
        if rates:
            print(f"{name}: median {statistics.median(rates):.3f} pairs/s")
    if args.out is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(steps, [a[s]["loss"] for s in steps], label=f"{args.run_a.name}")
        ax.plot(steps, [b[s]["loss"] for s in steps], "--", label=f"{args.run_b.name}")
        ax.set_xlabel("step")
        ax.set_ylabel("training loss (paper)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.out, dpi=100)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
