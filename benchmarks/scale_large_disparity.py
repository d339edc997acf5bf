"""``--scale`` on synthetic pairs whose disparities go past the networks' 192 px, and on ones that do not.

Two sets of ``--count`` validation pairs (seed 1001, never the held-out seed 0) at ``--size``
(default 384x1024), generator ``--version``: one with disparities up to ``--max-disp`` (default
320 px, beyond the networks' search), one up to 192 px (what the networks cover).  The default
predictor runs on each at every ``--scales`` value; the script prints EPE / D1 / bad-2 and the
mean seconds per pair, per set and scale::

    python benchmarks/scale_large_disparity.py --count 10 [--scales 1 0.5] [--precision fp32]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deeppruner.data import open_dataset
from deeppruner.data.synthetic import SyntheticConfig
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.loading import load_predictor


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--size", type=int, nargs=2, default=[384, 1024], metavar=("H", "W"))
    p.add_argument("--version", type=int, default=2)
    p.add_argument("--max-disp", type=float, default=320.0)
    p.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.5])
    p.add_argument("--precision", default="fp32")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    predictors = {s: load_predictor(precision=args.precision, scale=s) for s in args.scales}
    print(f"{args.count} pairs at {args.size[0]}x{args.size[1]}, version {args.version}, {args.precision}; "
          "EPE px / D1 % / bad-2 % / s a pair")
    for top in (args.max_disp, 192.0):
        data = open_dataset("synthetic", count=args.count, size=tuple(args.size), seed=1001,
                            config=SyntheticConfig(version=args.version, max_disp=top))
        rows: dict[float, list[list[float]]] = {s: [] for s in args.scales}
        for i in range(args.count):
            s = data.load(i)
            for scale, predictor in predictors.items():
                start = time.perf_counter()
                d, _ = predictor.predict(s.left, s.right, seed=0)
                spent = time.perf_counter() - start
                rows[scale].append([epe(d, s.disparity, s.valid), d1(d, s.disparity, s.valid),
                                    bad_pixel(d, s.disparity, s.valid, 2.0), spent])
        reach = max(float(np.nanmax(np.where(data.load(i).valid, data.load(i).disparity, np.nan)))
                    for i in range(min(3, args.count)))
        print(f"disparities up to {top:g} px (largest in the first pairs: {reach:.0f} px)")
        for scale, values in rows.items():
            m = np.mean(values, axis=0)
            print(f"  --scale {scale:<5g} {m[0]:7.3f} / {m[1]:6.2f} / {m[2]:6.2f} / {m[3]:6.2f} s")


if __name__ == "__main__":
    main()
