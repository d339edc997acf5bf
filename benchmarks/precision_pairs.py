"""Per-pixel distance of the fp32 kernels from the exact model, on matchable and unmatchable pairs.

For one weights file (Fast or Best) it runs the exact model and ``--precision fp32`` on the same
pairs and PatchMatch noise (seed 0), ``--filter none``, and prints mean / 99th percentile / share
over 0.5 px / max of |fp32 - exact|:

* the random-noise pair of ``tests/cli/test_cli_predict.py`` with the impossible shift
  (disparity -6: every pixel a near-tie) and the same noise at disparity +6 (with its EPE
  against the true 6 px for both kernels);
* the first ``--pairs`` held-out synthetic pairs (v1, seed 0, 256x512) and their pool.

Usage::

    python benchmarks/precision_pairs.py WEIGHTS [--preset fast-kitti] [--pairs 6] [--threads 2]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from deeppruner.data.synthetic import SyntheticStereo
from deeppruner.inference.precision import apply_precision
from deeppruner.network.model import load_model
from deeppruner.network.patchmatch import make_patch_match_noise


def _row(name: str, diff: np.ndarray) -> str:
    return (f"{name}: mean {diff.mean():.4f} px, p99 {np.quantile(diff, 0.99):.3f} px, "
            f"over 0.5 px {100 * (diff > 0.5).mean():.2f} %, max {diff.max():.2f} px")


def main() -> None:
    """Print the table for the weights named on the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("weights")
    parser.add_argument("--preset", default="fast-kitti")
    parser.add_argument("--pairs", type=int, default=6, help="held-out pairs (default 6)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    exact = load_model(args.preset, args.weights).eval()
    fp32 = apply_precision(exact, "fp32")

    def run(model, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        noise = make_patch_match_noise(exact.config, *exact.padded_size(*left.shape[:2]), 0)
        with torch.no_grad():
            return model.predict(left.copy(), right.copy(), patch_match_noise=noise)[0]

    scene = np.random.default_rng(0).integers(0, 256, (256, 326, 3), dtype=np.uint8)
    a, b = np.ascontiguousarray(scene[:, 6:]), np.ascontiguousarray(scene[:, :320])
    print(_row("test pair, disparity -6", np.abs(run(fp32, a, b) - run(exact, a, b))))
    d32, dex = run(fp32, b, a), run(exact, b, a)
    print(_row("same noise, disparity +6", np.abs(d32 - dex))
          + f"; EPE exact {np.abs(dex - 6).mean():.3f}, fp32 {np.abs(d32 - 6).mean():.3f} px")
    pooled = []
    held_out = SyntheticStereo(count=20, size=(256, 512), version=1, seed=0)
    for i in range(args.pairs):
        s = held_out[i]
        pooled.append(np.abs(run(fp32, s.left, s.right) - run(exact, s.left, s.right)).ravel())
        print(_row(f"held-out pair {i}", pooled[-1]), flush=True)
    if pooled:
        print(_row(f"held-out pairs 0-{args.pairs - 1} pooled", np.concatenate(pooled)))


if __name__ == "__main__":
    main()
