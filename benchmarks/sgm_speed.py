"""Time the package's semi-global matching (``deeppruner.classical.sgm``) against baselines timed
in the same run: OpenCV's StereoSGBM (when ``opencv-python`` is installed) and, with ``--against
REV``, this module as it was at a git revision of this repository (read with ``git show``, so a
clone is needed for it).

Each row is the median of ``--repeats`` rounds after one warm-up, each round running every row
once in turn (so a VM whose speed drifts slows all rows alike), on one synthetic pair at
``--size``, with the default candidate's settings (192 disparities); ``workers`` is the number of
threads the SGM shares its paths among (the revision of ``--against`` runs with each too).  The
maps of the revision are compared with today's: the share of pixels whose disparity differs by
over 0.01 and 1 px, and whether both maps (disparity, left-right difference) are byte-equal.
Usage::

    python benchmarks/sgm_speed.py [--size 384 1248] [--repeats 3] [--workers 1 2] [--against 7c76df1]
        [--tolerances 0 2]

``--tolerances`` times today's module with each census tolerance (0: binary; default: the
candidate's); a revision without the option runs the binary census.

Timings are only meaningful on an otherwise idle machine (stop any training run first).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import numpy as np
import torch

from _args import interleaved_median_seconds, module_at, size_parser


def main() -> None:
    """Print each row's time and its ratio against the first row."""
    from deeppruner.classical.sgm import semi_global_matching
    from deeppruner.data import SyntheticStereo
    from deeppruner.inference.fusing import SGM_CANDIDATE

    parser = size_parser(__doc__.splitlines()[0], repeats=3)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="thread counts to time")
    parser.add_argument("--against", default=None, metavar="REV", help="also time the module at this git revision")
    parser.add_argument("--tolerances", type=float, nargs="+", default=None, metavar="T",
                        help="census tolerances to time (0: binary; default: the candidate's)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sample = SyntheticStereo(1, tuple(args.size), seed=7, version=1)[0]
    left, right = sample.left, sample.right
    rows: list[tuple[str, object]] = []  # (label, the call to time)
    h, w = args.size
    print(f"SGM, {h}x{w}, {SGM_CANDIDATE.max_disparity} disparities, fp32 host, median of {args.repeats} "
          f"interleaved rounds (after one warm-up); ratios against the first row")
    try:
        import cv2

        grey_l, grey_r = (cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY) for a in (left, right))
        cv2.setNumThreads(1)
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=SGM_CANDIDATE.max_disparity, blockSize=3,
                                     P1=8 * 9, P2=32 * 9, mode=cv2.STEREO_SGBM_MODE_HH)
        rows.append(("OpenCV SGBM, full 8 paths (HH), 1 thread", lambda: sgbm.compute(grey_l, grey_r)))
    except ImportError:
        print("(opencv-python is not installed: no OpenCV row)")
    previous = None
    if args.against:
        old = module_at("src/deeppruner/classical/sgm.py", args.against)
        old_config = old.SGMConfig(**{k: getattr(SGM_CANDIDATE, k) for k in old.SGMConfig.__dataclass_fields__})
        previous = old.semi_global_matching(left, right, old_config)
        for workers in args.workers:
            rows.append((f"ours at {args.against}, {workers} worker{'s' if workers > 1 else ''}",
                         partial(old.semi_global_matching, left, right, old_config, workers=workers)))
    for tolerance in args.tolerances or [SGM_CANDIDATE.census_tolerance]:
        config = dataclasses.replace(SGM_CANDIDATE, census_tolerance=tolerance)
        census = f"ternary {tolerance:g}" if tolerance else "binary"
        for workers in args.workers:
            rows.append((f"ours, {census}, {workers} worker{'s' if workers > 1 else ''}",
                         partial(semi_global_matching, left, right, config, workers=workers)))
    seconds = interleaved_median_seconds([run for _, run in rows], args.repeats)
    for (label, _), spent in zip(rows, seconds):
        print(f"{label:44s} {spent:7.3f} s   {spent / seconds[0]:5.2f}x")
    if previous is not None:
        now = semi_global_matching(left, right, SGM_CANDIDATE)
        change = np.abs(now[0] - previous[0])
        same = all(np.array_equal(a, b) for a, b in zip(now, previous))
        print(f"maps against {args.against}: {100 * np.mean(change > 0.01):.3f} % of pixels differ by > 0.01 px, "
              f"{100 * np.mean(change > 1):.3f} % by > 1 px; disparity and left-right difference "
              f"{'byte-equal' if same else 'NOT byte-equal'}")


if __name__ == "__main__":
    main()
