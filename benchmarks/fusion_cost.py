"""Time the learned fusion network alone (``deeppruner.network.fusion``) for several weight files.

The fusion runs after both networks and the median filter in ``--filter fusion``; this times only
its forward pass at a user-sized input (inference mode, float32; with ``--bf16`` each file again
as ``--precision bf16`` runs it, its convolutions under bfloat16 autocast), the median of
``--repeats``, each row's ratio against the first (by default the embedded file in float32).  A four-candidate fusion also
needs the SGM map (:func:`~deeppruner.inference.fusing.sgm_candidate`), timed apart and added.  The maps are those of one
synthetic pair, though the cost does not depend on their values.  Usage::

    python benchmarks/fusion_cost.py [--size 384 1248] [--threads 2] [--repeats 5]
        [--fusion LABEL=FILE ...] [--bf16]

Timings are only meaningful on an otherwise idle machine (stop any training run first).
"""

from __future__ import annotations

from itertools import product

import torch

from _args import median_seconds, size_parser


def main() -> None:
    """Print each fusion file's time and ratio."""
    from deeppruner.data import SyntheticStereo
    from deeppruner.inference.fusing import sgm_candidate
    from deeppruner.network.fusion import embedded_fusion_path, load_fusion

    parser = size_parser(__doc__.splitlines()[0], repeats=5)
    parser.add_argument("--fusion", action="append", default=[], metavar="LABEL=FILE",
                        help="a fusion weights file to time (repeatable); the embedded one is always first")
    parser.add_argument("--bf16", action="store_true",
                        help="also time each file with its convolutions in bfloat16 (--precision bf16)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    files = [("embedded", str(embedded_fusion_path()))]
    for item in args.fusion:
        label, sep, path = item.partition("=")
        if not sep:
            parser.error(f"--fusion {item}: expected LABEL=FILE")
        files.append((label, path))
    sample = SyntheticStereo(1, tuple(args.size), seed=7, version=1)[0]
    left = torch.from_numpy(sample.left).permute(2, 0, 1)[None]
    right = torch.from_numpy(sample.right).permute(2, 0, 1)[None]
    truth = torch.from_numpy(sample.disparity.astype("float32"))[None, None]
    maps = [truth, truth + 1.0, truth - 1.0, truth + 0.5]
    h, w = args.size
    kinds = ("fp32", "bf16") if args.bf16 else ("fp32",)
    print(f"fusion alone, {h}x{w}, {args.threads} threads, {' and '.join(kinds)}, median of {args.repeats} "
          "(after one warm-up)")
    base, sgm_seconds = None, None
    for (label, path), kind in product(files, kinds):
        model = load_fusion(path)
        m = model.config.candidates
        disparities = torch.cat(maps[:m], 1)
        uncertainties = torch.ones_like(disparities)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=kind == "bf16"):
            t = median_seconds(lambda: model(left, right, disparities, uncertainties), args.repeats)
        extra = ""
        if m == 4:
            if sgm_seconds is None:
                sgm_seconds = median_seconds(lambda: sgm_candidate(sample.left, sample.right), args.repeats)
            extra = f"  (network {t:.3f} s + SGM candidate {sgm_seconds:.3f} s)"
            t += sgm_seconds
        base = base or t
        print(f"{label:12s} {kind}  scale {model.config.scale}  {m} candidates  {t:7.3f} s   {t / base:.2f}x the first"
              f"{extra}")


if __name__ == "__main__":
    main()
