"""Plot training curves (loss terms and validation EPE / D1 over steps) from run logs.

    python benchmarks/plot_training.py RUN_DIR [RUN_DIR ...] -o docs/training_curves.png

Each RUN_DIR holds the ``log.jsonl`` that ``deeppruner train`` writes.  Runs are drawn one
after the other on a common step axis (phase 2 continues where phase 1 ended), so a recipe of
several phases reads as one curve.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def read_log(run: Path) -> list[dict]:
    """The entries of ``run/log.jsonl``, in file order."""
    lines = (run / "log.jsonl").read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def moving_average(values: list[float], n: int) -> list[float]:
    """Trailing mean over up to ``n`` entries (the first ones average what exists so far)."""
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v
        if i >= n:
            total -= values[i - n]
        out.append(total / min(i + 1, n))
    return out


def main() -> None:
    """Parse arguments and write the figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--terms", nargs="+", help="loss terms to draw (default: every term logged)")
    parser.add_argument("--smooth", type=int, default=1,
                        help="moving average over this many log entries (batch-2 losses are noisy)")
    args = parser.parse_args()
    fig, (ax_loss, ax_epe, ax_d1) = plt.subplots(1, 3, figsize=(15, 4))
    offset = 0
    for run in args.runs:
        entries = read_log(run)
        train = [e for e in entries if e.get("kind") == "train"]
        val = [e for e in entries if e.get("kind") == "val"]
        terms = sorted({k for e in train for k in e if k not in ("kind", "step", "epoch", "lr", "pairs_per_s")})
        for term in [t for t in terms if not args.terms or t in args.terms]:
            xs = [offset + e["step"] for e in train if term in e]
            ys = moving_average([e[term] for e in train if term in e], args.smooth)
            ax_loss.plot(xs, ys, label=f"{run.name}: {term}", linewidth=1)
        if val:
            ax_epe.plot([offset + e["step"] for e in val], [e["epe"] for e in val], "o-", label=run.name)
            ax_d1.plot([offset + e["step"] for e in val], [e["d1"] for e in val], "o-", label=run.name)
        offset += max((e["step"] for e in train), default=0)
    ax_loss.set(title="training loss terms (px)" + (f", mean of {args.smooth} logs" if args.smooth > 1 else ""), xlabel="step", yscale="log")
    ax_epe.set(title="validation EPE (px)", xlabel="step")
    ax_d1.set(title="validation D1 (%)", xlabel="step")
    save_figure(fig, (ax_loss, ax_epe, ax_d1), args.out, legend_size=6)


def save_figure(fig, axes, out: Path, legend_size: int) -> None:
    """Grid and legend on each of ``axes``, then ``fig`` written to ``out`` (folders made)."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=legend_size, loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
