"""``--scale`` (a number or ``auto``) on synthetic pairs whose disparities reach past what the networks match well.

Sets of ``--count`` synthetic pairs (``--seed``, default the validation seed 1001; never the
held-out seed 0) at ``--size`` (default 384x1024), one per generator version of ``--versions``
and disparity top of ``--max-disps``.  The default predictor runs on each at every ``--scales``
value (numbers in (0, 1] or ``auto``); the script prints EPE / D1 / bad-2 (%), the mean
seconds per pair and, for ``auto``, the scales it chose, per set and scale, and with
``--json`` writes the rows (with each pair's scores) to a file::

    python benchmarks/scale_large_disparity.py --count 12 --seed 3003 --scales 1 auto \\
        --versions 1 2 --max-disps 320 256 192 128 [--precision bf16] [--json out.json]

``--reaches R [R ...]`` (and ``--quantiles Q [Q ...]``, default 95, and ``--shrunk-reaches S
[S ...]``, default the same as the reach) also scores ``--scale auto`` as it would be with
``RangeProbeConfig(reach=R, shrunk_reach=S, quantile=Q)``, without running it: each pair is
probed (:func:`~deeppruner.inference.scaling.probe_disparity_range`, once per quantile) and takes
its fixed-scale row's scores at the scale :func:`~deeppruner.inference.scaling.choose_scale`
picks, so ``--scales`` must hold every scale picked; each rule prints its per-pair EPE / D1 /
bad-2 difference from the first (mean +- standard error).  ``--from-json FILE`` scores such rules
on the per-pair rows of an earlier run's JSON (its pairs regenerated and probed; no network
runs).  (Where ``--vertical-align auto`` resamples a pair, the real ``auto`` probes the resampled
pair again and may pick otherwise; rare.)

    python benchmarks/scale_large_disparity.py --from-json out.json --reaches 144 160 --quantiles 95 98 \\
        --shrunk-reaches 144 192
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from dataclasses import replace
from itertools import product

import numpy as np
import torch

from deeppruner.data import open_dataset
from deeppruner.data.synthetic import SyntheticConfig
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.notes import prediction_notes
from deeppruner.inference.scaling import (DisparityRangeNote, RangeProbeConfig, choose_scale, parse_scale,
                                          probe_disparity_range)

from _args import paired_difference


def paired(a: np.ndarray, b: np.ndarray) -> str:
    """``mean +- standard error`` of the per-pair differences ``a - b``, per metric (columns)."""
    return ", ".join("{:+.3f} +- {:.3f}".format(*paired_difference(a[:, k], b[:, k])) for k in range(a.shape[1]))


def score_rules(rows: dict[object, list[list[float]]], estimates: dict[float, list],
                reaches: list[float], quantiles: list[float],
                shrunk_reaches: list[float | None] | None = None) -> list[dict]:
    """Print and return ``--scale auto``'s scores under each rule (reach x shrunk reach x
    quantile; a shrunk reach of None is the reach) on one set: each pair's fixed-scale scores
    (``rows[scale][pair]``: EPE, D1, bad-2, ...) at the scale the rule picks from the pair's probe
    (``estimates[quantile][pair]``); differences from the first rule."""
    out: list[dict] = []
    first = None
    first_name = None
    for r, sr, q in product(reaches, shrunk_reaches or [None], quantiles):
        config = replace(RangeProbeConfig(), reach=r, shrunk_reach=sr, quantile=q)
        name = f"reach {r:g}" + (f"/{sr:g}" if sr is not None else "") + f" q{q:g}"
        picks = [choose_scale(e, config) for e in estimates[q]]
        missing = sorted({sc for sc in picks if sc not in rows}, reverse=True)
        if missing:
            raise SystemExit(f"error: {name} picks --scale {', '.join(map(str, missing))}; add it to --scales")
        values = np.array([rows[sc][i][:3] for i, sc in enumerate(picks)])
        m = values.mean(axis=0)
        if first is None:
            first, first_name = values, name
        counts = ", ".join(f"{k:g} x{v}" for k, v in sorted(Counter(picks).items(), reverse=True))
        print(f"  {name:<20s} {m[0]:7.3f} / {m[1]:6.2f} / {m[2]:6.2f}   {counts}; "
              f"minus {first_name}: {paired(values, first)}")
        out.append({"reach": r, "shrunk_reach": sr, "quantile": q, "epe": m[0], "d1": m[1], "bad2": m[2],
                    "chosen": dict(Counter(map(str, picks))), "probe": [e.disparity for e in estimates[q]],
                    "pairs": values.tolist()})
    return out


def probes(left: np.ndarray, right: np.ndarray, quantiles: list[float]) -> dict[float, object]:
    """The pair's probe at each quantile."""
    return {q: probe_disparity_range(left, right, replace(RangeProbeConfig(), quantile=q)) for q in quantiles}


def rules_from_json(path: str, reaches: list[float], quantiles: list[float],
                    shrunk_reaches: list[float | None] | None = None) -> list[dict]:
    """Score the rules on the fixed-scale per-pair rows of an earlier run's JSON."""
    with open(path) as f:
        saved = json.load(f)
    a = saved["args"]
    print(f"rules on {path}: {a['count']} pairs a set at {a['size'][0]}x{a['size'][1]}, seed {a['seed']}, "
          f"{saved['precision']}; EPE px / D1 % / bad-2 %")
    report = []
    for version, top in product(a["versions"], a["max_disps"]):
        rows = {float(r["scale"]): r["pairs"] for r in saved["rows"]
                if r.get("version") == version and r.get("max_disp") == top and "pairs" in r
                and not isinstance(r.get("scale", "auto"), str)}
        data = open_dataset("synthetic", count=a["count"], size=tuple(a["size"]), seed=a["seed"],
                            config=SyntheticConfig(version=version, max_disp=top))
        estimates: dict[float, list] = {q: [] for q in quantiles}
        for i in range(a["count"]):
            sample = data.load(i)
            for q, e in probes(sample.left, sample.right, quantiles).items():
                estimates[q].append(e)
        print(f"version {version}, disparities up to {top:g} px")
        report += [dict(version=version, max_disp=top, **row)
                   for row in score_rules(rows, estimates, reaches, quantiles, shrunk_reaches)]
    return report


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
    p.add_argument("--reaches", type=float, nargs="*", default=[],
                   help="score --scale auto at these RangeProbeConfig.reach values from the fixed-scale rows")
    p.add_argument("--quantiles", type=float, nargs="+", default=[RangeProbeConfig().quantile],
                   help="... and at these RangeProbeConfig.quantile values")
    p.add_argument("--shrunk-reaches", type=float, nargs="+", default=None,
                   help="... and at these RangeProbeConfig.shrunk_reach values (default: the reach)")
    p.add_argument("--from-json", default=None, help="score --reaches/--quantiles on this run's JSON; no network runs")
    args = p.parse_args()
    if args.seed == 0:
        p.error("--seed 0 is the held-out synthetic set; use a validation seed")
    if (any(not r > 0 for r in args.reaches + (args.shrunk_reaches or []))
            or any(not 0 < q <= 100 for q in args.quantiles)):
        p.error("--reaches, --shrunk-reaches: each reach must be > 0 px; --quantiles: each in (0, 100]")
    if args.shrunk_reaches and not args.reaches:
        p.error("--shrunk-reaches needs --reaches")
    if args.from_json:
        if not args.reaches:
            p.error("--from-json needs --reaches")
        report = rules_from_json(args.from_json, args.reaches, args.quantiles, args.shrunk_reaches)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"args": vars(args), "rows": report}, f, indent=1)
        return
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
            estimates: dict[float, list] = {q: [] for q in args.quantiles}
            for i in range(args.count):
                s = data.load(i)
                reach.append(float(np.percentile(s.disparity[s.valid], 99)))
                if args.reaches:
                    for q, e in probes(s.left, s.right, args.quantiles).items():
                        estimates[q].append(e)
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
                               "true_p99_mean": float(np.mean(reach)), "pairs": values})
            if args.reaches:
                report += [dict(version=version, max_disp=top, **row)
                           for row in score_rules(rows, estimates, args.reaches, args.quantiles,
                                                  args.shrunk_reaches)]
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "precision": precision, "rows": report}, f, indent=1)


if __name__ == "__main__":
    main()
