"""EPE / D1 / bad-2 of model specs on the packaged demo pair, filtered and not (exact kernels).

Usage::

    python benchmarks/demo_pair_scores.py best-kitti+fast-kitti fast-kitti [--precision exact] [--seed 0]
"""

from __future__ import annotations

import argparse

from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.combine import split_model_spec
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.fusing import fusion_applies
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.planes import refine_with_planes
from deeppruner.inference.predictor import FilteredPredictor
from deeppruner.io import read_kitti_disparity, read_pair
from deeppruner.network.fusion import load_fusion


def main() -> None:
    """Print one row per spec and filter setting (each filter with --planes off, then auto)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("specs", nargs="+", help="--model values (presets, files, A+B)")
    parser.add_argument("--precision", default="exact")
    parser.add_argument("--seed", type=int, default=0,
                        help="PatchMatch noise seed (0: predict's; tests/inference/test_combine.py uses 3)")
    args = parser.parse_args()
    paths = demo_asset_paths()
    left, right = read_pair(paths["left"], paths["right"])
    truth, valid = read_kitti_disparity(paths["gt"])
    for spec in args.specs:
        # One network run per spec, filtered the ways --filter median / joint / fusion would filter
        # it with --planes off (FilteredPredictor's own default), then each with the plane stage.
        network = load_predictor(spec, precision=args.precision, filter="none", scale=1.0)
        maps, uncertainties = network.predict_candidates(left, right, seed=args.seed)
        rows = [("median", FilteredPredictor(network).filter_candidates(left, maps, uncertainties)[0])]
        if len(maps) > 1:
            joint = FilteredPredictor(network, joint=True)
            rows.append(("joint", joint.filter_candidates(left, maps, uncertainties)[0]))
        if fusion_applies(split_model_spec(spec)):
            fused = FilteredPredictor(network, fusion=load_fusion())
            rows.append(("fusion", fused.filter_candidates(left, maps, uncertainties, right_rgb=right)[0]))
        raw = network.pick_candidate(maps, uncertainties)[0]
        rows += [(f"{name} --planes auto", refine_with_planes(disparity, left)[0]) for name, disparity in rows]
        for filter_name, disparity in rows + [("none", raw)]:
            print(f"{spec} --filter {filter_name}: EPE {epe(disparity, truth, valid):.3f} px, "
                  f"D1 {d1(disparity, truth, valid):.2f} %, "
                  f"bad-2 {bad_pixel(disparity, truth, valid, 2.0):.2f} %", flush=True)


if __name__ == "__main__":
    main()
