"""OpenCV's semi-global matching (SGBM) next to our models on the same held-out synthetic pairs.

Users compare us with SGBM first, and the held-out real pairs (kept outside the project) put
SGBM well ahead of the embedded default (issue 12).  This script measures the same comparison
where ground truth is ours: the README's held-out synthetic set (version 1, 20 pairs at
256x512) and a version-2 set, with SGBM set up as the issue describes it (128 disparities,
holes filled).  Besides all valid pixels it scores the *interior* (valid pixels more than 4 px
from a ground-truth disparity edge) and the *edges* apart, so sub-pixel precision on smooth
surfaces and behaviour at discontinuities can be told apart.  Usage::

    pip install opencv-python-headless
    python benchmarks/sgbm_baseline.py [--count 20] [--versions 1 2] [--models best-kitti fast-kitti]
        [--num-disp 128 192] [--filters none median joint fusion planes] [--json OUT.json]

``--filters`` runs every method as it comes (``none``) and followed by the product's weighted
median (``median``, :func:`deeppruner.inference.filtering.weighted_median_filter`; for SGBM,
which has no uncertainty, colour weights only), so the filter's gain is seen on SGBM too;
``joint`` is ``--filter joint`` (models only: a combined model's maps filtered together) and
``fusion`` is ``--filter fusion`` (the embedded ``best-kitti+fast-kitti`` only), all with ``--planes
off`` as before the plane stage existed, and ``planes`` is the default's whole filter, ``--filter
fusion --planes auto``.  The package's own
semi-global matching (:func:`deeppruner.inference.fusing.sgm_candidate`, 192 disparities) gets
the same rows as SGBM.

Accuracy only: the script prints no timings (runs on a busy machine must not be quoted).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

import numpy as np


def fill_holes(disparity: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Fill ``invalid`` pixels row by row with the smaller (background) of the nearest valid
    disparities, as the package's SGM does (:func:`deeppruner.classical.winners.fill_from_background`);
    rows without a valid pixel become 0.  float32 HxW."""
    import torch

    from deeppruner.classical.winners import fill_from_background

    filled = fill_from_background(torch.from_numpy(np.asarray(disparity, np.float32)),
                                  torch.from_numpy(np.asarray(invalid, bool)))
    return filled.numpy()


def edge_band(disparity: np.ndarray, step: float = 2.0, width: int = 4) -> np.ndarray:
    """Pixels within ``width`` px of a jump in the true ``disparity`` (Sobel magnitude > ``step``)."""
    from scipy import ndimage

    d = np.nan_to_num(disparity.astype(np.float64))
    jump = (np.abs(ndimage.sobel(d, axis=1)) + np.abs(ndimage.sobel(d, axis=0))) > step
    return ndimage.binary_dilation(jump, iterations=width)


def sgbm_predictor(num_disp: int, block: int = 5) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A ``predict_fn(left, right) -> disparity`` (uint8 HxWx3 in, float32 HxW out) using SGBM.

    Settings follow OpenCV's stereo_match sample for colour images (P1/P2 scaled by the block
    area, uniqueness 10, speckle filtering, 3-way mode); pixels SGBM leaves invalid (its
    negative codes, the left border it cannot match) are filled by :func:`fill_holes`.
    """
    import cv2

    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disp, blockSize=block,
        P1=8 * 3 * block * block, P2=32 * 3 * block * block, disp12MaxDiff=1,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)

    def predict(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        # OpenCV wants BGR; the order of channels barely matters to SGBM, but keep it right.
        raw = matcher.compute(left[..., ::-1].copy(), right[..., ::-1].copy())
        disparity = raw.astype(np.float32) / 16.0  # fixed point, 4 fractional bits
        return fill_holes(disparity, raw < 0)

    return predict


def main(argv: list[str] | None = None) -> int:
    """Print (and optionally write) EPE / D1 / bad-2 of SGBM and of our models per synthetic set."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=20, help="pairs per set (default 20, the README's)")
    parser.add_argument("--versions", type=int, nargs="+", default=[1, 2], help="generator versions (default 1 2)")
    parser.add_argument("--models", nargs="*", default=["best-kitti", "fast-kitti"],
                        help="our presets or weight files (default: the two embedded defaults)")
    parser.add_argument("--num-disp", type=int, nargs="+", default=[128, 192],
                        help="SGBM disparity ranges, multiples of 16 (default 128 192)")
    parser.add_argument("--filters", nargs="+", default=["none", "median"], choices=["none", "median", "joint", "fusion", "planes"],
                        help="each method without and/or with the weighted median (default both)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--json", default=None, help="also write the table as JSON here")
    args = parser.parse_args(argv)
    try:
        import cv2  # noqa: F401
    except ImportError:
        print("sgbm_baseline.py: needs OpenCV (pip install opencv-python-headless)", file=sys.stderr)
        return 2
    if any(n <= 0 or n % 16 for n in args.num_disp):
        print(f"sgbm_baseline.py: --num-disp must be positive multiples of 16, got {args.num_disp}",
              file=sys.stderr)
        return 2

    import torch

    from deeppruner.data import open_dataset
    from deeppruner.errors import DeepPrunerInputError
    from deeppruner.evaluation.evaluate import write_report
    from deeppruner.evaluation.metrics import aggregate, compute_metrics
    from deeppruner.inference.combine import split_model_spec
    from deeppruner.inference.filtering import filter_disparity
    from deeppruner.inference.fusing import check_fusion_parts, sgm_candidate
    from deeppruner.inference.loading import load_predictor
    from deeppruner.inference.predictor import with_filter

    torch.set_num_threads(args.threads)
    def median(fn: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None]]
               ) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None]]:
        def run(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
            disp, unc = fn(left, right)
            return filter_disparity(disp, left, unc), unc
        return run

    # Every method maps (left, right) to (disparity, uncertainty or None).
    Method = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None]]
    methods: dict[str, Method] = {}
    for n in args.num_disp:
        sgbm: Method = lambda left, right, f=sgbm_predictor(n): (f(left, right), None)
        if "none" in args.filters:
            methods[f"SGBM {n} (holes filled)"] = sgbm
        if "median" in args.filters:
            methods[f"SGBM {n} (holes filled) + median"] = median(sgbm)
    # the package's own semi-global matching (the four-candidate fusion's last candidate)
    ours: Method = lambda left, right: (sgm_candidate(left, right)[0], None)
    if "none" in args.filters:
        methods["deeppruner SGM 192 (checked, filled)"] = ours
    if "median" in args.filters:
        methods["deeppruner SGM 192 (checked, filled) + median"] = median(ours)
    try:
        for spec in args.models:
            # The product's own --filter (with_filter, as predict applies it) on one loaded model.
            network = load_predictor(spec, precision="exact", filter="none", scale=1.0)
            for option, suffix in (("none", ""), ("median", " + median"), ("joint", " + joint median"),
                                   ("fusion", " + median + fusion"), ("planes", " + median + fusion + planes")):
                if option in args.filters:
                    filter_name = "fusion" if option == "planes" else option
                    if filter_name == "fusion":
                        check_fusion_parts(split_model_spec(spec))
                    predictor = with_filter(network, filter_name, planes="auto" if option == "planes" else "off")
                    methods[f"deeppruner {spec}{suffix}"] = lambda left, right, p=predictor: p.predict(left, right, seed=0)
    except DeepPrunerInputError as exc:
        print(f"sgbm_baseline.py: {exc}", file=sys.stderr)
        return 2
    rows: list[dict[str, Any]] = []
    print(f"{'set':<16} {'method':<50} {'EPE px':>8} {'D1 %':>7} {'bad-2 %':>8} "
          f"{'int. bad-2':>10} {'edge bad-2':>10}")
    for version in args.versions:
        dataset = open_dataset("synthetic", None, None, count=args.count, size=(256, 512), version=version)
        samples = [dataset[i] for i in range(len(dataset))]
        bands = [edge_band(s.disparity) for s in samples]
        for name, fn in methods.items():
            per: dict[str, list[dict[str, float]]] = {"all": [], "interior": [], "edge": []}
            for sample, band in zip(samples, bands):
                disp = np.asarray(fn(sample.left, sample.right)[0], np.float32)
                valid = sample.valid & np.isfinite(sample.disparity)
                for region, mask in (("all", valid), ("interior", valid & ~band), ("edge", valid & band)):
                    if mask.any():
                        per[region].append(compute_metrics(disp, sample.disparity, mask))
            mean = {region: aggregate(m)["mean"] for region, m in per.items() if m}
            row = {"set": f"synthetic v{version} x{args.count}", "method": name,
                   "epe": mean["all"]["epe_all"], "d1": mean["all"]["d1_all"], "bad2": mean["all"]["bad2_all"],
                   "interior_bad2": mean["interior"]["bad2_all"], "interior_epe": mean["interior"]["epe_all"],
                   "edge_bad2": mean["edge"]["bad2_all"], "edge_epe": mean["edge"]["epe_all"]}
            rows.append(row)
            print(f"{row['set']:<16} {name:<50} {row['epe']:8.3f} {row['d1']:7.2f} {row['bad2']:8.2f} "
                  f"{row['interior_bad2']:10.2f} {row['edge_bad2']:10.2f}", flush=True)
    if args.json:
        write_report(args.json, {"command": sys.argv, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
