"""Score SGM settings one at a time around the fusion candidate's on synthetic validation pairs.

Each row changes one field of :data:`~deeppruner.inference.fusing.SGM_CANDIDATE` and scores
:func:`~deeppruner.classical.sgm.semi_global_matching` on the first ``--count`` pairs of the
validation sets (seed 1001, 256x512, generator versions 1 and 2; never the held-out sets): EPE
and bad-2 of the filled map over the valid pixels, bad-2 among the pixels that pass the
left-right check, and the share that pass (density).  Usage::

    python benchmarks/sgm_settings.py [--count 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

VARIANTS = [("p1", (5.0, 20.0)), ("p2", (60.0, 240.0)), ("window", (1, 5)), ("p2_gradient", (0.0, 4.0, 16.0))]


def main() -> None:
    """Print each setting's scores per set."""
    from deeppruner.classical.sgm import semi_global_matching
    from deeppruner.data import open_dataset
    from deeppruner.inference.fusing import SGM_CANDIDATE

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=50, help="pairs of each validation set")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    sets = {}
    for version in (1, 2):
        data = open_dataset("synthetic", None, None, count=args.count, size=(256, 512), version=version, seed=1001)
        sets[version] = [data[i] for i in range(args.count)]
    rows = [("candidate", SGM_CANDIDATE)]
    rows += [(f"{field}={value}", dataclasses.replace(SGM_CANDIDATE, **{field: value}))
             for field, values in VARIANTS for value in values]
    print(f"{args.count} validation pairs a set: EPE px / bad-2 % / bad-2 % where checked / density %")
    out = {}
    for name, config in rows:
        start = time.perf_counter()
        scores = {}
        for version, samples in sets.items():
            epe, bad2, checked_bad2, density = [], [], [], []
            for s in samples:
                d, difference = semi_global_matching(s.left, s.right, config, workers=1)
                error = np.abs(d - s.disparity)[s.valid]
                ok = (difference <= 1.0)[s.valid]
                epe.append(error.mean())
                bad2.append(100 * (error > 2).mean())
                checked_bad2.append(100 * (error[ok] > 2).mean() if ok.any() else 0.0)
                density.append(100 * ok.mean())
            scores[f"v{version}"] = [float(np.mean(v)) for v in (epe, bad2, checked_bad2, density)]
        out[name] = scores
        text = "   ".join(f"{k}: {e:.2f} / {b:.1f} / {c:.1f} / {n:.1f}" for k, (e, b, c, n) in scores.items())
        print(f"{name:18s} {text}   ({time.perf_counter() - start:.0f} s)", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"count": args.count, "seed": 1001, "scores": out}, indent=1))


if __name__ == "__main__":
    main()
