"""What ``--vertical-align auto`` does to the default on synthetic pairs with known vertical errors.

Each validation pair (``deeppruner evaluate --dataset synthetic --synthetic-seed 1001``'s set,
never the held-out seed 0) is generated without its own vertical shift, and its right view is
then resampled by each imposed offset field (px; positive: the right view's content lower):

* ``none`` (the pair as generated), ``plus1`` (+1 everywhere), ``minus2`` (-2 everywhere),
* ``rot2`` (a rotation: -1 at the left edge to +1 at the right), ``mix`` (+0.7, a rotation of
  1.5 px across and a vertical scale of -1 px top to bottom),

plus ``natural``: the pair as the generator makes it (version 2: a uniform shift of up to 0.5 px,
the case the set's own numbers include).  Every row is scored ``off`` (the pair as given) and
with the correction (``auto``; ``offset``: the offset-only model), each from the same first
prediction, as mean +- standard error of the per-pair difference from ``off``, with the number
of pairs the correction touched (a :class:`~deeppruner.inference.alignment.MisalignmentWarning`)::

    python benchmarks/vertical_misalignment.py --version 2 --count 30 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
import torch

from deeppruner.data import open_dataset
from deeppruner.data.synthetic import SyntheticConfig
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.alignment import (AlignConfig, AlignedPredictor, MisalignmentWarning, offset_field,
                                            resample_rows)
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.predictor import Predictor

SIZE = (256, 512)
SEED = 1001
FIELDS = {"none": (0.0, 0.0, 0.0), "plus1": (1.0, 0.0, 0.0), "minus2": (-2.0, 0.0, 0.0),
          "rot2": (0.0, 2.0, 0.0), "mix": (0.7, 1.5, -1.0)}


class _Replay(Predictor):
    """``base`` whose first ``predict`` call returns a stored prediction (the ``off`` one)."""

    def __init__(self, base: Predictor, first: tuple[np.ndarray, np.ndarray]) -> None:
        self.base, self.first, self.config = base, first, base.config

    def predict(self, left_rgb, right_rgb, seed=0):
        if self.first is not None:
            out, self.first = self.first, None
            return out
        return self.base.predict(left_rgb, right_rgb, seed=seed)


def _moved(right: np.ndarray, params: tuple[float, float, float]) -> np.ndarray:
    """``right`` with its content moved down by the field ``params`` (resampled at ``y - dy``)."""
    if not any(params):
        return right
    return resample_rows(right, -offset_field(np.array(params), *right.shape[:2]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--version", type=int, default=2)
    p.add_argument("--count", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    base_cfg = SyntheticConfig(version=args.version)
    clean = open_dataset("synthetic", count=args.count, size=SIZE, seed=SEED,
                         config=SyntheticConfig(version=args.version, vertical_shift=0.0))
    natural = open_dataset("synthetic", count=args.count, size=SIZE, seed=SEED, config=base_cfg)
    predictor = load_predictor(precision="fp32", align="off", scale=1.0)
    modes = {"auto": AlignConfig(), "offset": AlignConfig(model="offset")}
    rows: dict[str, list[list[float]]] = {}
    start = time.time()
    for i in range(args.count):
        sample, own = clean.load(i), natural.load(i)
        cases = [(name, sample, _moved(sample.right, f)) for name, f in FIELDS.items()]
        cases.append(("natural", own, own.right))
        for name, s, right in cases:
            def score(d: np.ndarray, s=s) -> list[float]:
                return [epe(d, s.disparity, s.valid), d1(d, s.disparity, s.valid),
                        bad_pixel(d, s.disparity, s.valid, 2.0)]

            first = predictor.predict(s.left, right, seed=0)
            rows.setdefault(f"{name}/off", []).append(score(first[0]) + [0.0])
            for mode, cfg in modes.items():
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", MisalignmentWarning)
                    d, _ = AlignedPredictor(_Replay(predictor, first), cfg).predict(s.left, right, seed=0)
                touched = float(any(issubclass(w.category, MisalignmentWarning) for w in caught))
                rows.setdefault(f"{name}/{mode}", []).append(score(d) + [touched])
        print(f"{i + 1}/{args.count} pairs, {time.time() - start:.0f} s", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"version": args.version, "count": i + 1, "rows": rows}, f)
    print(f"version {args.version}, {args.count} pairs; EPE px / D1 % / bad-2 %, minus off (mean +- s.e.)")
    for key, values in rows.items():
        a = np.asarray(values)
        ref = np.asarray(rows[key.split("/")[0] + "/off"])
        diff = a[:, :3] - ref[:, :3]
        se = diff.std(0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.zeros(3)
        cells = " / ".join(f"{m:.3f}" for m in a[:, :3].mean(0))
        delta = " / ".join(f"{m:+.3f} +- {e:.3f}" for m, e in zip(diff.mean(0), se))
        print(f"{key:15s} {cells:26s} {delta}   touched {int(a[:, 3].sum())}")


if __name__ == "__main__":
    main()
