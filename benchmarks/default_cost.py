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
speed affects them alike.  ``--against REV --rounds N`` times the whole package at a git revision
as well: a temporary worktree of REV, and N rounds each running this script (with the other
options given) once in REV's tree and once in this one, in fresh processes, alternately; it prints
each spec's median over the rounds in both trees, their ratio and the round-by-round ratios.
Timings are only meaningful on an otherwise idle machine (stop any training run first).
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from _args import interleaved_median_seconds, size_parser

_ROW = re.compile(r"^(.*?)\s+(\d+\.\d+) s\s+\d+\.\d+x the first$")


def _child_argv(argv: list[str]) -> list[str]:
    """``argv`` without ``--against REV`` and ``--rounds N``."""
    out, skip = [], 0
    for arg in argv:
        if skip:
            skip -= 1
        elif arg in ("--against", "--rounds"):
            skip = 1
        elif not arg.startswith(("--against=", "--rounds=")):
            out.append(arg)
    return out


def _timed_rows(tree: Path, argv: list[str]) -> dict[str, float]:
    """This script run in ``tree`` (its package first on the path): each spec's seconds."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree / "src"), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, str(tree / "benchmarks" / "default_cost.py"), *argv], env=env,
                          capture_output=True, text=True, check=True)
    return {m.group(1).strip(): float(m.group(2)) for m in map(_ROW.match, done.stdout.splitlines()) if m}


def _against(revision: str, rounds: int, argv: list[str]) -> None:
    """Time the package at ``revision`` and this tree's in alternating fresh processes."""
    here = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as tmp:
        there = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(there), revision], cwd=here, check=True)
        try:
            times: dict[str, list[list[float]]] = {}
            for _ in range(rounds):
                for k, tree in enumerate((there, here)):
                    for label, seconds in _timed_rows(tree, argv).items():
                        times.setdefault(label, [[], []])[k].append(seconds)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(there)], cwd=here, check=False)
    print(f"medians over {rounds} rounds, each running {revision} and this tree once, alternately")
    for label, (before, now) in times.items():
        if len(before) == len(now) == rounds:
            each = " ".join(f"{b_now / b_then:.2f}" for b_then, b_now in zip(before, now))
            print(f"{label:70s} {statistics.median(before):7.3f} s at {revision}, {statistics.median(now):7.3f} s "
                  f"now   {statistics.median(now) / statistics.median(before):.2f}x (rounds: {each})")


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
    parser.add_argument("--against", default=None, metavar="REV",
                        help="also time the package at this git revision, in alternating fresh processes")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of --against (default 3)")
    args = parser.parse_args()
    if args.against:
        _against(args.against, args.rounds, _child_argv(sys.argv[1:]))
        return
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
