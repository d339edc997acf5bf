"""Plot the training curves of the learned fusion from ``recipes/train_fusion.py`` run logs.

    python benchmarks/plot_fusion.py RUN.jsonl [RUN.jsonl ...] -o docs/training_curves_fusion.png

Each entry of a fusion log is the mean over its last 50 steps of the training loss, the fused
map's EPE on the training crops (``epe``) and the EPE of the map it starts from, the default's
median-filtered pick (``epe_filtered``), on the same crops.  The crops differ from one entry to
the next, so both EPEs are noisy; their difference is not, and it is what the fusion learned:
the third panel draws ``epe - epe_filtered`` (below zero: the fusion beats the filter).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from plot_training import moving_average, save_figure


def read_fusion_log(path: Path) -> list[dict]:
    """The entries of a fusion ``log.jsonl`` in step order, a resumed run's repeats dropped
    (the last entry of each step wins: it is the one the finished run's weights follow)."""
    by_step: dict[int, dict] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip():
            entry = json.loads(line)
            by_step[int(entry["step"])] = entry
    return [by_step[s] for s in sorted(by_step)]


def main() -> None:
    """Parse arguments and write the figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="+", type=Path, help="fusion log.jsonl files (one curve each)")
    parser.add_argument("--labels", nargs="+", help="one label per log (default: the file names)")
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--smooth", type=int, default=4, help="moving average over this many log entries")
    args = parser.parse_args()
    labels = args.labels or [p.stem for p in args.logs]
    if len(labels) != len(args.logs):
        parser.error(f"--labels: {len(labels)} labels for {len(args.logs)} logs")
    fig, (ax_loss, ax_epe, ax_gain) = plt.subplots(1, 3, figsize=(15, 4))
    for path, label in zip(args.logs, labels):
        entries = read_fusion_log(path)
        steps = [e["step"] for e in entries]
        ax_loss.plot(steps, moving_average([e["loss"] for e in entries], args.smooth), label=label, linewidth=1)
        line, = ax_epe.plot(steps, moving_average([e["epe"] for e in entries], args.smooth),
                            label=f"{label}: fused", linewidth=1)
        ax_epe.plot(steps, moving_average([e["epe_filtered"] for e in entries], args.smooth), "--",
                    color=line.get_color(), label=f"{label}: median-filtered pick", linewidth=1)
        gain = [e["epe"] - e["epe_filtered"] for e in entries]
        ax_gain.plot(steps, moving_average(gain, args.smooth), label=label, linewidth=1)
    smooth = f", mean of {args.smooth} logs" if args.smooth > 1 else ""
    ax_loss.set(title=f"training loss (smooth L1, px){smooth}", xlabel="step")
    ax_epe.set(title=f"EPE on the training crops (px){smooth}", xlabel="step")
    ax_gain.set(title=f"fused minus median-filtered EPE (px){smooth}", xlabel="step")
    ax_gain.axhline(0.0, color="black", linewidth=0.5)
    save_figure(fig, (ax_loss, ax_epe, ax_gain), args.out, legend_size=7)


if __name__ == "__main__":
    main()
