"""Time what ``deeppruner predict`` runs for several ``--model`` specs, in one run.

The default model is a combination (``best-kitti+fast-kitti``: both networks, each pixel from
the less uncertain, then the weighted median filter); this prints the end-to-end
``predict`` time of each spec on one synthetic pair, the median of ``--repeats`` runs, with its
ratio against the first spec (by default Best alone, filtered: the default before the
combination).  Usage::

    python benchmarks/default_cost.py [--size 384 1248] [--threads 2] [--repeats 3]
        [--precision fp32 [bf16 ...]] [--filters median] [--models best-kitti fast-kitti best-kitti+fast-kitti]

Every model runs with every ``--filters`` entry (``median fusion`` times the default pair with
and without the learned fusion in one run; a filter a model does not take is skipped) and every
``--aligns`` entry (``--vertical-align``; ``off auto`` times what the misalignment check costs on
this well-rectified pair: one estimate, no second prediction) and every ``--scales`` entry
(``--scale``; ``1 auto`` times the range probe with what it chooses: this pair's
disparities reach about 166 px at the default size, so ``auto`` runs it at 3/4; with
``--max-disp 128`` it stays at its own size and the difference is the probe's cost alone).

The runs are timed in interleaved rounds (every spec once per round), so a drift of the VM's
speed affects them alike.  Timings are only meaningful on an otherwise idle machine (stop any
training run first).
"""

from __future__ import annotations

import torch

from _args import interleaved_median_seconds, size_parser


def main() -> None:
    """Print the timings and ratios."""
    from deeppruner.data import SyntheticStereo
    from deeppruner.inference.combine import split_model_spec
    from deeppruner.inference.fusing import fusion_applies
    from deeppruner.inference.loading import load_predictor
    from deeppruner.inference.scaling import parse_scale

    parser = size_parser(__doc__.splitlines()[0], repeats=3)
    parser.add_argument("--precision", nargs="+", default=["fp32"],
                        help="one or more --precision values, each timed in this run (default fp32)")
    parser.add_argument("--filters", nargs="+", default=["median"])
    parser.add_argument("--models", nargs="+", default=["best-kitti", "fast-kitti", "best-kitti+fast-kitti"])
    parser.add_argument("--aligns", nargs="+", default=["auto"], choices=("auto", "off"))
    parser.add_argument("--scales", nargs="+", default=["auto"], type=parse_scale)
    parser.add_argument("--max-disp", type=float, default=None,
                        help="the synthetic pair's largest disparity (default: the generator's, "
                             "min(192, width / 4))")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    extra = {} if args.max_disp is None else {"max_disp": args.max_disp}
    sample = SyntheticStereo(1, tuple(args.size), seed=7, version=1, **extra)[0]
    h, w = args.size
    print(f"{h}x{w}, {args.threads} threads, {' '.join(args.precision)}, "
          f"median of {args.repeats} interleaved rounds (after one warm-up each)")
    base = None
    runs = [(spec, f, a, p, s) for p in args.precision for spec in args.models for f in args.filters
            for a in args.aligns for s in args.scales if f != "fusion" or fusion_applies(split_model_spec(spec))]

    def label(spec: str, filter_name: str, align: str, precision: str, scale: object) -> str:
        return (f"{spec} --filter {filter_name}" + (f" --vertical-align {align}" if len(args.aligns) > 1 else "")
                + (f" --precision {precision}" if len(args.precision) > 1 else "")
                + (f" --scale {scale}" if len(args.scales) > 1 else ""))

    predictors = [load_predictor(spec, precision=precision, filter=filter_name, align=align, scale=scale)
                  for spec, filter_name, align, precision, scale in runs]
    seconds = interleaved_median_seconds(
        [lambda p=p: p.predict(sample.left, sample.right) for p in predictors], args.repeats)
    for run, t in zip(runs, seconds):
        base = base or t
        print(f"{label(*run):80s} {t:7.3f} s   {t / base:.2f}x the first")


if __name__ == "__main__":
    main()
