"""``deeppruner evaluate``: metrics of a model on a stereo benchmark or a synthetic set."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_MODEL
from .options import (add_align_option, add_filter_option, add_precision_option, add_random_weights_option,
                      add_scale_option)

from ..data import DATASETS


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``evaluate`` and its options."""
    p = subparsers.add_parser(
        "evaluate", help="EPE / D1 / bad-N and uncertainty metrics on a dataset",
        description="Evaluate a model on a dataset with ground truth: per-image and mean "
                    "EPE, D1 (all/noc, KITTI 2015 bg/fg), bad-0.5..4, runtime, and the "
                    "uncertainty sparsification analysis (AUSE).")
    p.add_argument("--dataset", required=True, choices=DATASETS)
    p.add_argument("--root", default=None, metavar="DIR",
                   help="dataset folder (for synthetic: a folder written by the generator; "
                        "without it pairs are generated on the fly)")
    p.add_argument("--split", default=None, metavar="NAME",
                   help="split: sceneflow train|test|all; kitti training|train|val|testing|"
                        "combined; default: the whole set")
    p.add_argument("--model", default=None, metavar="PRESET_OR_PATH",
                   help="preset (best-kitti, best-sceneflow, fast-kitti, fast-sceneflow) or a "
                        "checkpoint file; several joined by '+' keep each pixel from the least "
                        "uncertain (default: " + DEFAULT_MODEL + ")")
    p.add_argument("--preset", default=None,
                   help="preset of a checkpoint given with --model (default: read from the "
                        "checkpoint, else guessed)")
    add_random_weights_option(p)
    p.add_argument("--json", default=None, metavar="FILE", help="write the full report as JSON")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="evaluate only the first N pairs")
    p.add_argument("--max-disp", type=float, default=None, metavar="D",
                   help="only count pixels with true disparity below D (SceneFlow: 192)")
    p.add_argument("--error-maps", default=None, metavar="DIR",
                   help="write colour-coded error maps to DIR")
    p.add_argument("--count", type=int, default=20,
                   help="synthetic without --root: number of generated pairs (default 20)")
    p.add_argument("--size", type=int, nargs=2, default=(256, 512), metavar=("H", "W"),
                   help="synthetic without --root: image size (default 256 512)")
    p.add_argument("--synthetic-version", type=int, default=1, metavar="V",
                   help="synthetic without --root: generator version (default 1, the fixed held-out set "
                        "of the README; 2 is the richer world the default model trains on)")
    p.add_argument("--synthetic-seed", type=int, default=0, metavar="S",
                   help="synthetic without --root: seed of the generated set (default 0, the held-out "
                        "set; training uses other seeds, and benchmarks/NOTES_train.md names the "
                        "validation seeds used to choose settings: 1001 for v1, 2001 for v2)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--seed", type=int, default=0, help="seed of the PatchMatch noise (default 0)")
    add_precision_option(p)
    add_filter_option(p)
    add_align_option(p)
    add_scale_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Open the dataset, load the model, evaluate, print a summary and write the JSON."""
    from ..data import open_dataset
    from ..evaluation.evaluate import evaluate, summary_lines, write_report
    from ..inference.loading import load_predictor, model_label
    from ..io import check_output_dir, check_output_file

    if args.limit is not None and args.limit <= 0:
        raise DeepPrunerInputError(f"--limit must be positive, got {args.limit}")
    if args.count < 1:
        raise DeepPrunerInputError(f"--count must be at least 1, got {args.count}")
    if min(args.size) < 1:
        raise DeepPrunerInputError(f"--size must be positive, got {args.size[0]} {args.size[1]}")
    if args.max_disp is not None and args.max_disp <= 0:
        raise DeepPrunerInputError(f"--max-disp must be positive, got {args.max_disp}")
    # Outputs are checked before the (long) run, so a bad path cannot waste it.
    if args.json is not None:
        check_output_file(args.json, "--json")
    if args.error_maps is not None:
        check_output_dir(args.error_maps, "--error-maps")
    kwargs: dict[str, Any] = {}
    if args.dataset == "synthetic" and args.root is None:
        kwargs = {"count": args.count, "size": tuple(args.size), "version": args.synthetic_version,
                  "seed": args.synthetic_seed}
    dataset = open_dataset(args.dataset, args.root, args.split, **kwargs)
    if len(dataset) == 0:
        raise DeepPrunerInputError(
            f"{args.root}: no {args.dataset} pairs found"
            + (f" in split {args.split!r}" if args.split else ""))
    predictor = load_predictor(args.model, args.preset, device=args.device, precision=args.precision,
                               random_weights=args.random_weights, filter=args.filter, planes=args.planes,
                               align=args.vertical_align, scale=args.scale)
    from ..inference.alignment import MisalignmentWarning
    from ..inference.notes import prediction_notes
    from ..inference.scaling import DisparityRangeNote

    seed = args.seed
    realigned, downscaled = [0], [0]

    def predict_fn(left, right):
        with prediction_notes() as notes:
            out = predictor.predict(left, right, seed=seed)
        realigned[0] += any(isinstance(n, MisalignmentWarning) for n in notes)
        downscaled[0] += any(isinstance(n, DisparityRangeNote) for n in notes)
        return out

    report = evaluate(predict_fn, dataset, limit=args.limit, max_disp=args.max_disp,
                      progress=not args.quiet, error_map_dir=args.error_maps,
                      dataset_name=args.dataset)
    report["model"] = {"spec": model_label(args.model, args.preset, args.random_weights),
                       "preset": args.preset,
                       "weights_source": getattr(predictor, "weights_source", "unknown"),
                       "random_weights": args.random_weights,
                       "precision": getattr(predictor, "precision", args.precision),
                       "filter": predictor.filter_name,
                       "vertical_align": args.vertical_align,
                       "scale": args.scale}
    # How many pairs --vertical-align auto found misaligned (and predicted again from resampled rows).
    report["vertically_misaligned_pairs"] = realigned[0]
    report["downscaled_pairs"] = downscaled[0]  # --scale auto shrank them (DisparityRangeNote)
    report["split"] = args.split
    if not args.quiet:
        print("\n".join(summary_lines(report)))
    if args.json:
        write_report(args.json, report)
        if not args.quiet:
            print(f"report written to {args.json}", file=sys.stderr)
    return 0
