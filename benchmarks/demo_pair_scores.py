"""EPE / D1 / bad-2 of model specs on the packaged demo pair, filtered and not (exact kernels).

Usage::

    python benchmarks/demo_pair_scores.py best-kitti+fast-kitti fast-kitti [--precision exact]
"""

from __future__ import annotations

import argparse

from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.combine import combine_by_uncertainty
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.filtering import filter_disparity
from deeppruner.inference.loading import load_predictor
from deeppruner.io import read_kitti_disparity, read_pair


def main() -> None:
    """Print one row per spec and filter setting."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("specs", nargs="+", help="--model values (presets, files, A+B)")
    parser.add_argument("--precision", default="exact")
    args = parser.parse_args()
    paths = demo_asset_paths()
    left, right = read_pair(paths["left"], paths["right"])
    truth, valid = read_kitti_disparity(paths["gt"])
    for spec in args.specs:
        # One network run per spec: --filter median / joint filter these same maps
        # (FilteredPredictor), so they are applied here instead of predicting again.
        network = load_predictor(spec, precision=args.precision, filter="none")
        maps, uncertainties = network.predict_candidates(left, right, seed=0)
        raw, uncertainty = combine_by_uncertainty(list(maps), list(uncertainties))
        rows = [("median", filter_disparity(raw, left, uncertainty))]
        if len(maps) > 1:
            rows.append(("joint", filter_disparity(maps, left, uncertainties,
                                                   map_weights=network.candidate_weights())))
        for filter_name, disparity in rows + [("none", raw)]:
            print(f"{spec} --filter {filter_name}: EPE {epe(disparity, truth, valid):.3f} px, "
                  f"D1 {d1(disparity, truth, valid):.2f} %, "
                  f"bad-2 {bad_pixel(disparity, truth, valid, 2.0):.2f} %", flush=True)


if __name__ == "__main__":
    main()
