"""Compare uncertainty forms for the fused map (``--filter fusion``) on a synthetic validation set.

The fused disparity is what the default returns; this scores how well several per-pixel
uncertainties rank its errors, by the sparsification AUSE (EPE and D1, per pair, then averaged),
each as mean +- standard error of its per-pair difference from the pick's confidence-range width
(``um``, what the fusion returned before 2026-12-23).  ``spread`` is max - min of the fused map,
the filtered map and both networks' maps; ``dev`` the mean distance of these candidates from the
fused map; ``hypot`` = sqrt(um^2 + spread^2).  With a four-candidate fusion (the SGM map last,
as the default has since 2026-12-24) the forms with a ``4`` count the SGM map among the
candidates (``spread4``, ``dev4``; ``hypot4``, what
:func:`~deeppruner.inference.fusing.fused_uncertainty` returns since then, and ``hypot`` with a
three-candidate fusion; ``hypot4c`` counts it only where it passed its left-right check) and ``hypot+lr`` adds its capped left-right difference as a third
independent error.  The networks' and SGM's maps come from
``benchmarks/validate_candidates.py``'s cache (exact kernels, PatchMatch seed 0), so the set is
the one it scores (seed 1001)::

    python benchmarks/fusion_uncertainty.py --version 1 --count 100 --cache /tmp/val [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    """Print each form's mean AUSE and its difference from ``um``."""
    sys.path.insert(0, str(Path(__file__).parent))
    from _args import paired_difference
    from validate_candidates import network_maps, sgm_maps

    from deeppruner.data import open_dataset
    from deeppruner.evaluation.metrics import sparsification
    from deeppruner.inference.combine import combine_by_uncertainty
    from deeppruner.inference.filtering import MedianFilterConfig, filter_disparity
    from deeppruner.inference.fusing import candidate_spread, fuse_maps, fused_uncertainty, with_sgm_candidate
    from deeppruner.network.fusion import load_fusion

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--version", type=int, choices=(1, 2), required=True)
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--cache", type=Path, required=True, help="validate_candidates.py's map cache")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None, help="also write every pair's AUSE here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = open_dataset("synthetic", None, None, count=args.count, size=(256, 512), version=args.version, seed=1001)
    samples = [data[i] for i in range(args.count)]
    bd, bu = network_maps("best-kitti", samples, args.version, args.cache)
    fd, fu = network_maps("fast-kitti", samples, args.version, args.cache)
    model = load_fusion()
    four = model.config.candidates == 4
    sgm = sgm_maps(samples, args.version, args.cache) if four else None
    scores: dict[str, list[float]] = {}
    for i, s in enumerate(samples):
        pick, um = combine_by_uncertainty([bd[i], fd[i]], [bu[i], fu[i]])
        dm = filter_disparity(pick, s.left, um, MedianFilterConfig())
        candidates = np.stack([dm, bd[i], fd[i]])
        given = None if sgm is None else (sgm[0][i], sgm[1][i])
        every, widths = with_sgm_candidate(model.config.candidates, candidates, np.stack([um, bu[i], fu[i]]),
                                           s.left, s.right, sgm=given)
        fused = fuse_maps(model, s.left, s.right, every, widths)
        spread = candidate_spread(fused, candidates)
        dev = np.abs(candidates - fused).mean(0)
        forms = {"um": um, "spread": spread, "dev": dev, "um+spread": um + spread, "um+dev": um + dev,
                 "hypot": np.hypot(um, spread)}
        if four:
            spread4 = candidate_spread(fused, every)
            forms.update({"spread4": spread4, "dev4": np.abs(every - fused).mean(0),
                          "hypot4": fused_uncertainty(fused, every, um),
                          "hypot+lr": np.sqrt(um ** 2 + spread ** 2 + widths[3] ** 2)})
            # the SGM map only where it passed its left-right check (not its background fill)
            checked = np.where(widths[3] <= 1.0, every[3], fused)
            forms["hypot4c"] = np.hypot(um, candidate_spread(fused, np.concatenate([candidates, checked[None]])))
        for name, u in forms.items():
            for metric in ("epe", "d1"):
                scores.setdefault(f"{name} {metric}", []).append(
                    sparsification(fused, s.disparity, u, s.valid, metric=metric).ause)
    print(f"v{args.version}, {args.count} pairs, seed 1001: AUSE of the fused map, minus um's, mean +- standard error")
    for key, values in scores.items():
        mean, se = paired_difference(values, scores[f"um {key.split()[-1]}"])
        print(f"{key:16s} {np.mean(values):8.4f}   {mean:+.4f} +- {se:.4f}")
    if args.json:
        args.json.write_text(json.dumps({"version": args.version, "count": args.count, "seed": 1001,
                                         "ause": scores}, indent=1))


if __name__ == "__main__":
    main()
