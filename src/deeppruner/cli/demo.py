"""``deeppruner demo``: the default model on the shipped stereo pair, with timings and errors."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_MODEL
from .options import add_align_option, add_filter_option, add_precision_option, add_scale_option

DEFAULT_OUT_DIR = "deeppruner-demo"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``demo`` and its options."""
    p = subparsers.add_parser(
        "demo", help="run the default model on the bundled stereo pair",
        description=f"Run the default model ({DEFAULT_MODEL}: both embedded networks, each pixel "
                    "from the less uncertain) on the stereo pair shipped with the package and "
                    "write its disparity, colour map and uncertainty map.")
    p.add_argument("-o", "--output-dir", default=DEFAULT_OUT_DIR, metavar="OUT_DIR",
                   help=f"folder for the outputs (default: {DEFAULT_OUT_DIR})")
    p.add_argument("--model", default=DEFAULT_MODEL, metavar="PRESET",
                   help="a preset, or presets joined by '+' (default: " + DEFAULT_MODEL + ")")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    add_precision_option(p)
    add_filter_option(p)
    add_align_option(p)
    add_scale_option(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner demo``; returns the exit code."""
    from ..evaluation.metrics import d1, epe
    from ..inference.combine import split_model_spec
    from ..inference.demo import run_demo
    from ..io import check_output_dir, read_kitti_disparity
    from ..network.config import PRESETS
    from ..network.devices import check_device

    check_device(args.device)
    unknown = [m for m in split_model_spec(args.model) if m not in PRESETS]
    if unknown:
        raise DeepPrunerInputError(f"--model {args.model}: {unknown[0]!r} is not a preset; demo takes "
                                   f"{', '.join(PRESETS)}, or several joined by '+'")
    check_output_dir(args.output_dir, "-o/--output-dir")
    report = run_demo(args.output_dir, args.model, device=args.device, precision=args.precision,
                      filter=args.filter, planes=args.planes, align=args.vertical_align, scale=args.scale)
    h, w = report.size
    if report.trained:
        print(f"model: {args.model}, weights {report.weights_source}, precision {report.precision}, "
              f"filter {report.filter}")
    else:
        print(f"model: {split_model_spec(args.model)[0]} with UNTRAINED (randomly initialised) weights - no trained default "
              "ships with this installation, so the disparity below is meaningless; pass trained "
              "weights to 'deeppruner predict --model FILE'")
    t = report.timings
    print(f"load {t['load']:.2f} s, inference {t['inference']:.2f} s ({w}x{h}), "
          f"writing {t['writing']:.2f} s")
    if report.ground_truth is not None:
        gt, valid = read_kitti_disparity(report.ground_truth)
        print(f"against the shipped ground truth: EPE {epe(report.disparity, gt, valid):.2f} px, "
              f"D1 {d1(report.disparity, gt, valid):.1f} %")
    print("wrote:")
    for path in report.paths:
        print(f"  {path}")
    return 0
