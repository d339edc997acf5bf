"""Time the plane stage (``--planes auto``, :mod:`deeppruner.inference.planes`) against the median filter.

Both run on the same map of one synthetic pair at a user-sized input (version 2, the indoor-like
world, whose walls and floors are the stage's work): the median filter
(:func:`~deeppruner.inference.filtering.filter_disparity`, what every filtered default runs) is the
baseline, timed in the same interleaved rounds, and the plane stage's segmentation
(:func:`~deeppruner.inference.planes.flat_segments`) is timed apart as well, and so is the small
median that ends ``--planes auto`` (:data:`~deeppruner.inference.filtering.FINAL_MEDIAN`).  The map is the
truth plus noise and outliers: the stage's cost depends on the image's segments and on how many
of them it fits, not on how good the map is.  Usage::

    python benchmarks/plane_cost.py [--size 384 1248] [--threads 2] [--repeats 5]

Timings are only meaningful on an otherwise idle machine (stop any training run first).
"""

from __future__ import annotations

import numpy as np
import torch

from _args import interleaved_median_seconds, size_parser


def main() -> None:
    """Print the median filter's, the segmentation's, the plane stage's and the final median's times
    and ratios."""
    from deeppruner.data import SyntheticStereo
    from deeppruner.inference.filtering import FINAL_MEDIAN, filter_disparity
    from deeppruner.inference.planes import flat_segments, refine_with_planes

    args = size_parser(__doc__.splitlines()[0], repeats=5).parse_args()
    torch.set_num_threads(args.threads)
    sample = SyntheticStereo(1, tuple(args.size), seed=7, version=2)[0]
    rng = np.random.default_rng(0)
    disparity = np.nan_to_num(sample.disparity).astype(np.float32) + rng.normal(0, 1, sample.disparity.shape)
    outliers = rng.random(disparity.shape) < 0.1
    disparity[outliers] += rng.uniform(-20, 20, outliers.sum())
    disparity = np.clip(disparity, 0, None).astype(np.float32)
    uncertainty = np.ones_like(disparity)
    runs = {"median filter (baseline)": lambda: filter_disparity(disparity, sample.left, uncertainty),
            "flat segments alone": lambda: flat_segments(sample.left),
            "plane stage (segments + planes)": lambda: refine_with_planes(disparity, sample.left),
            "final median (FINAL_MEDIAN)": lambda: filter_disparity(disparity, sample.left, None, FINAL_MEDIAN)}
    seconds = interleaved_median_seconds(list(runs.values()), args.repeats)
    h, w = args.size
    _, replaced = refine_with_planes(disparity, sample.left)
    print(f"{h}x{w}, {args.threads} threads, median of {args.repeats} interleaved rounds; "
          f"the planes cover {100 * replaced.mean():.1f} % of the pixels")
    for (label, _), t in zip(runs.items(), seconds):
        print(f"  {label:32s} {t:.3f} s  {t / seconds[0]:.2f}x")


if __name__ == "__main__":
    main()
