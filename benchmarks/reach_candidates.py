"""Network files alone on synthetic sets of chosen size and disparity reach, against a reference file.

Each ``--models`` entry (``LABEL=SPEC``: an embedded preset such as ``fast-kitti``, or a weights
file read with ``--preset``) runs with no filter, no vertical alignment and scale 1, so the
numbers are the network's own, on every set of ``--sets``.  A set is ``V:HxW`` (generator
version V at that size, its default disparity top min(192, W/4)) or ``V:HxW:TOP`` (disparities
up to TOP px), ``--count`` pairs of the validation seed 1001 by default (never the held-out seed
0).  Per set and model the script prints EPE / D1 / bad-2 (%) and the per-pair EPE difference
from the first model with its standard error, and ``--json`` keeps every per-pair score::

    python benchmarks/reach_candidates.py --preset fast-kitti --count 24 \\
        --models shipped=fast-kitti new=runs/fast_mean.pt \\
        --sets 1:256x512 2:256x512 1:384x1024:192 2:384x1024:192 [--json out.json]

It judges a network trained for a longer reach: the far sets show the gain, the 256x512 sets (the
held-out sets' form) what it costs in the range the default is tuned for.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from deeppruner.data import open_dataset
from deeppruner.data.synthetic import SyntheticConfig
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.loading import load_predictor

from _args import paired_difference


def parse_set(text: str) -> tuple[int, tuple[int, int], float | None]:
    """``V:HxW[:TOP]`` as (version, (H, W), top or None)."""
    parts = text.split(":")
    try:
        version = int(parts[0])
        h, w = (int(v) for v in parts[1].lower().split("x"))
        top = float(parts[2]) if len(parts) == 3 else None
    except (IndexError, ValueError):
        raise argparse.ArgumentTypeError(f"a set is V:HxW or V:HxW:TOP, got {text!r}") from None
    if len(parts) > 3:
        raise argparse.ArgumentTypeError(f"a set is V:HxW or V:HxW:TOP, got {text!r}")
    return version, (h, w), top


def parse_model(text: str) -> tuple[str, str]:
    """``LABEL=SPEC`` as (label, spec)."""
    label, sep, spec = text.partition("=")
    if not sep or not label or not spec:
        raise argparse.ArgumentTypeError(f"a model is LABEL=SPEC, got {text!r}")
    return label, spec


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=parse_model, nargs="+", required=True, metavar="LABEL=SPEC")
    p.add_argument("--preset", default=None, help="the preset of weights files (e.g. fast-kitti)")
    p.add_argument("--sets", type=parse_set, nargs="+", required=True, metavar="V:HxW[:TOP]")
    p.add_argument("--count", type=int, default=24)
    p.add_argument("--seed", type=int, default=1001)
    p.add_argument("--precision", default="exact")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.seed == 0:
        p.error("seed 0 is the held-out set; choose with the validation seed 1001 or another")
    torch.set_num_threads(args.threads)
    predictors = {label: load_predictor(spec, preset=args.preset if spec.endswith(".pt") else None,
                                        filter="none", align="off", scale=1.0, precision=args.precision)
                  for label, spec in args.models}
    labels = list(predictors)
    print(f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{args.threads} threads, precision {args.precision}, seed {args.seed}, {args.count} pairs a set")
    report: dict[str, object] = {"models": dict(args.models), "seed": args.seed, "count": args.count,
                                 "precision": args.precision, "sets": {}}
    for version, size, top in args.sets:
        config = SyntheticConfig(version=version) if top is None else SyntheticConfig(version=version, max_disp=top)
        data = open_dataset("synthetic", count=args.count, size=size, seed=args.seed, config=config)
        scores: dict[str, list[list[float]]] = {k: [] for k in labels}
        start = time.perf_counter()
        for i in range(args.count):
            sample = data.load(i)
            for label, predictor in predictors.items():
                disparity, _ = predictor.predict(sample.left, sample.right, seed=0)
                gt, valid = sample.disparity, sample.valid
                scores[label].append([epe(disparity, gt, valid), d1(disparity, gt, valid),
                                      bad_pixel(disparity, gt, valid, 2.0)])
        name = f"v{version} {size[0]}x{size[1]} to {top if top is not None else 'min(192, W/4)'} px"
        print(f"{name}  ({time.perf_counter() - start:.0f} s)")
        reference = np.array(scores[labels[0]])[:, 0]
        for label in labels:
            rows = np.array(scores[label])
            mean, se = paired_difference(rows[:, 0], reference)
            print(f"  {label:>12s}  EPE {rows[:, 0].mean():6.3f}  D1 {rows[:, 1].mean():6.2f}  "
                  f"bad-2 {rows[:, 2].mean():6.2f}  EPE - {labels[0]} {mean:+.3f} +- {se:.3f}", flush=True)
        report["sets"][name] = scores  # type: ignore[index]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
