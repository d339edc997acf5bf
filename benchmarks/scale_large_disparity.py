"""``--scale`` (a number or ``auto``) on synthetic pairs whose disparities reach past what the networks match well.

Sets of ``--count`` synthetic pairs (``--seed``, default the validation seed 1001; never the
held-out seed 0) at ``--size`` (default 384x1024), one per generator version of ``--versions``
and disparity top of ``--max-disps``.  The default predictor runs on each at every ``--scales``
value (numbers in (0, 1] or ``auto``); the script prints EPE / D1 / bad-2 (%), the mean
seconds per pair and, for ``auto``, the scales it chose, per set and scale, and with
``--json`` writes the rows to a file::

    python benchmarks/scale_large_disparity.py --count 12 --seed 3003 --scales 1 auto \\
        --versions 1 2 --max-disps 320 256 192 128 [--precision bf16] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter

import numpy as np
import torch

from deeppruner.data import open_dataset
from deeppruner.data.synthetic import SyntheticConfig
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.notes import prediction_notes
from deeppruner.inference.scaling import DisparityRangeNote, parse_scale


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--seed", type=int, default=1001)
    p.add_argument("--size", type=int, nargs=2, default=[384, 1024], metavar=("H", "W"))
    p.add_argument("--versions", type=int, nargs="+", default=[2])
    p.add_argument("--max-disps", type=float, nargs="+", default=[320.0, 192.0])
    p.add_argument("--scales", type=parse_scale, nargs="+", default=[1.0, 0.5])
    p.add_argument("--precision", default="auto")
    p.add_argument("--vertical-align", default="off")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.seed == 0:
        p.error("--seed 0 is the held-out synthetic set; use a validation seed")
    torch.set_num_threads(args.threads)
    predictors = {s: load_predictor(precision=args.precision, scale=s, align=args.vertical_align)
                  for s in args.scales}
    precision = getattr(next(iter(predictors.values())), "precision", args.precision)
    print(f"{args.count} pairs a set at {args.size[0]}x{args.size[1]}, seed {args.seed}, {precision}, "
          f"--vertical-align {args.vertical_align}; {platform.processor() or platform.machine()}, "
          f"{args.threads} threads; EPE px / D1 % / bad-2 % / s a pair")
    report = []
    for version in args.versions:
        for top in args.max_disps:
            data = open_dataset("synthetic", count=args.count, size=tuple(args.size), seed=args.seed,
                                config=SyntheticConfig(version=version, max_disp=top))
            rows: dict[object, list[list[float]]] = {s: [] for s in args.scales}
            chosen: dict[object, Counter] = {s: Counter() for s in args.scales}
            reach = []
            for i in range(args.count):
                s = data.load(i)
                reach.append(float(np.percentile(s.disparity[s.valid], 99)))
                for scale, predictor in predictors.items():
                    start = time.perf_counter()
                    with prediction_notes() as notes:
                        d, _ = predictor.predict(s.left, s.right, seed=0)
                    spent = time.perf_counter() - start
                    picked = [n for n in notes if isinstance(n, DisparityRangeNote)]
                    chosen[scale][str(picked[0]).split("--scale ")[1].split()[0] if picked else "1"] += 1
                    rows[scale].append([epe(d, s.disparity, s.valid), d1(d, s.disparity, s.valid),
                                        bad_pixel(d, s.disparity, s.valid, 2.0), spent])
            print(f"version {version}, disparities up to {top:g} px (true p99 mean {np.mean(reach):.0f} px)")
            for scale, values in rows.items():
                m = np.mean(values, axis=0)
                picks = ", ".join(f"{k} x{v}" for k, v in sorted(chosen[scale].items())) if scale == "auto" else ""
                print(f"  --scale {scale!s:<5} {m[0]:7.3f} / {m[1]:6.2f} / {m[2]:6.2f} / {m[3]:6.2f} s  {picks}")
                report.append({"version": version, "max_disp": top, "scale": scale, "epe": m[0], "d1": m[1],
                               "bad2": m[2], "seconds": m[3], "chosen": dict(chosen[scale]),
                               "true_p99_mean": float(np.mean(reach))})
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "precision": precision, "rows": report}, f, indent=1)


if __name__ == "__main__":
    main()
