"""Time the weighted median filter against the network it follows, in one run.

Prints, for one image size: the network's ``predict`` (the default model, ``--precision``),
the filter (:func:`deeppruner.inference.filtering.weighted_median_filter`, bisection) and a
sort-based weighted median of the same window (the obvious implementation, as the baseline the
bisection replaced), and the filter on two maps (a combined model's parts: interleaved, the
default, and with every map's whole window), each the median of ``--repeats`` runs, with
ratios.  With ``--against REV`` the filter as it was at a git revision of this repository is
timed too, on one map and on two, in interleaved rounds with today's, and their outputs compared
byte for byte.  Usage::

    python benchmarks/filter_bench.py [--size 384 1248] [--threads 2] [--repeats 3]
        [--preset best-kitti] [--precision fp32] [--against REV]

Timings are only meaningful on an otherwise idle machine (stop any training run first).
"""

from __future__ import annotations

import numpy as np
import torch

from _args import interleaved_median_seconds, median_seconds, module_at, size_parser


def sorted_median(cands: torch.Tensor, weights: torch.Tensor, iterations: int) -> torch.Tensor:
    """Baseline median of a tile: sort the K candidates, take the lower weighted median.

    Passed to the filter as ``median_of``, so windows, weights and tiling are the filter's own
    and only the way the median is found differs."""
    values, order = cands.sort(0)
    cum = weights.gather(0, order).cumsum(0)
    k = (cum < cum[-1:] * 0.5).sum(0, keepdim=True).clamp(max=len(cands) - 1)
    return values.gather(0, k)[0]


def main() -> None:
    """Print the timings and ratios."""
    from deeppruner.data import SyntheticStereo
    from deeppruner.inference.filtering import MedianFilterConfig, weighted_median_filter
    from deeppruner.inference.loading import load_predictor

    parser = size_parser(__doc__.splitlines()[0], repeats=3)
    parser.add_argument("--preset", default="best-kitti")
    parser.add_argument("--precision", default="fp32")
    parser.add_argument("--against", default=None, metavar="REV", help="also time the filter at this git revision")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sample = SyntheticStereo(1, tuple(args.size), seed=7, version=1)[0]
    predictor = load_predictor(args.preset, precision=args.precision, filter="none", scale=1.0)
    disp, unc = predictor.predict(sample.left, sample.right)
    d = torch.from_numpy(disp)[None, None]
    u = torch.from_numpy(unc)[None, None]
    img = torch.from_numpy(sample.left.astype(np.float32)).permute(2, 0, 1)[None]
    cfg = MedianFilterConfig()
    with torch.inference_mode():
        t_net = median_seconds(lambda: predictor.predict(sample.left, sample.right), args.repeats)
        t_filter = median_seconds(lambda: weighted_median_filter(d, img, u, cfg), args.repeats)
        t_sort = median_seconds(lambda: weighted_median_filter(d, img, u, cfg, median_of=sorted_median), args.repeats)
        # Two maps: timing only, so the second is the first moved by half a pixel.
        d2, u2 = torch.cat([d, d + 0.5], 1), torch.cat([u, u], 1)
        t_two = median_seconds(lambda: weighted_median_filter(d2, img, u2, cfg), args.repeats)
        t_two_full = median_seconds(
            lambda: weighted_median_filter(d2, img, u2, MedianFilterConfig(interleave=False)), args.repeats)
        diff = (weighted_median_filter(d, img, u, cfg)
                - weighted_median_filter(d, img, u, cfg, median_of=sorted_median)).abs()
    h, w = args.size
    print(f"{h}x{w}, {args.threads} threads, {args.preset} {args.precision}, median of {args.repeats}")
    print(f"network predict      {t_net:7.3f} s")
    print(f"filter (bisection)   {t_filter:7.3f} s   {t_filter / t_net:.2f}x the network")
    print(f"filter (sort, ref.)  {t_sort:7.3f} s   {t_sort / t_net:.2f}x the network; "
          f"bisection is {t_sort / t_filter:.2f}x faster")
    print(f"filter, 2 maps       {t_two:7.3f} s   {t_two / t_filter:.2f}x one map (interleaved window)")
    print(f"filter, 2 maps whole {t_two_full:7.3f} s   {t_two_full / t_filter:.2f}x one map (interleave=False)")
    print(f"bisection vs sort: max |diff| {diff.max():.4f} px, mean {diff.mean():.5f} px")
    if args.against:
        old = module_at("src/deeppruner/inference/filtering.py", args.against)
        with torch.inference_mode():
            runs = [lambda f=f, a=a: f(*a, cfg) for a in ((d, img, u), (d2, img, u2))
                    for f in (old.weighted_median_filter, weighted_median_filter)]
            seconds = interleaved_median_seconds(runs, args.repeats)
            same = [torch.equal(old.weighted_median_filter(*a, cfg), weighted_median_filter(*a, cfg))
                    for a in ((d, img, u), (d2, img, u2))]
        for k, maps in enumerate(("1 map ", "2 maps")):
            before, now = seconds[2 * k], seconds[2 * k + 1]
            print(f"filter, {maps} at {args.against} {before:7.3f} s, today {now:7.3f} s   {now / before:.2f}x; "
                  f"outputs {'byte-equal' if same[k] else 'NOT byte-equal'}")


if __name__ == "__main__":
    main()
