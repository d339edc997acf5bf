"""``deeppruner predict``: disparity (and depth, uncertainty, point clouds) for stereo pairs.

The work is done by :mod:`deeppruner.inference` (pairs, checks, saving) and
:mod:`deeppruner.inference.video`; this module only maps options onto those functions.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import warnings
from pathlib import Path
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_MODEL
from .options import (add_align_option, add_filter_option, add_precision_option, add_random_weights_option,
                      add_scale_option)

DEFAULT_OUT_DIR = "deeppruner-output"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``predict`` and its options."""
    p = subparsers.add_parser(
        "predict", help="disparity maps for stereo pairs (files, folders, globs or videos)",
        description="Predict disparity for rectified stereo pairs. LEFT and RIGHT are two images, "
                    "two folders (pairs matched by file name) or two quoted glob patterns. Outputs "
                    "are named after the left image: <stem>_disp.png (KITTI uint16, disparity*256), "
                    "<stem>_disp.pfm, <stem>_disp.npy, <stem>_disp_color.png, <stem>_unc.*, "
                    "<stem>_depth.*, <stem>.ply.")
    p.add_argument("left", nargs="?", metavar="LEFT", help="left image, folder or glob pattern")
    p.add_argument("right", nargs="?", metavar="RIGHT", help="right image, folder or glob pattern")
    p.add_argument("-o", "--output-dir", default=DEFAULT_OUT_DIR, metavar="OUT_DIR",
                   help=f"folder for the outputs (default: {DEFAULT_OUT_DIR})")
    p.add_argument("--model", default=None, metavar="PRESET_OR_PATH",
                   help="preset name (default weights), checkpoint file, or an exported .onnx file "
                        "(run with onnxruntime); several joined by '+' keep each pixel from the "
                        "least uncertain (default: " + DEFAULT_MODEL + ")")
    p.add_argument("--preset", default=None, help="preset of a checkpoint given with --model "
                   "(default: read from the checkpoint), or the preset to run instead of --model")
    add_random_weights_option(p)
    p.add_argument("--format", default="png16", metavar="FORMATS",
                   help="comma-separated disparity formats: png16 (KITTI), pfm, npy (default: png16)")
    p.add_argument("--color", action="store_true", help="also write <stem>_disp_color.png")
    p.add_argument("--uncertainty", action="store_true",
                   help="also write the uncertainty (px; the confidence-range width, with --filter fusion combined with the "
                        "candidates' disagreement, with --planes auto with how far the plane stage moved the pixel): <stem>_unc.<format> and _unc_color.png")
    p.add_argument("--depth", action="store_true",
                   help="also write depth <stem>_depth.<format> (needs --focal/--baseline or --calib)")
    p.add_argument("--focal", type=float, default=None, help="focal length in pixels")
    p.add_argument("--baseline", type=float, default=None,
                   help="baseline; depth comes out in its unit (metres recommended)")
    p.add_argument("--calib", default=None, metavar="FILE",
                   help="KITTI calib_cam_to_cam.txt or Middlebury calib.txt (depth in metres)")
    p.add_argument("--ply", action="store_true", help="also write a coloured point cloud <stem>.ply (needs --depth)")
    p.add_argument("--ply-ascii", action="store_true", help="write the PLY as ASCII instead of binary")
    p.add_argument("--max-disp", type=float, default=None, metavar="D",
                   help="top of the colour scale in pixels, for every pair (default: the model's "
                        "max_disp, 192, over a numeric --scale; with --scale auto 192, or the map's "
                        "99.5th percentile for a pair it shrank whose map reaches further)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--backend", default=None, choices=("torch", "onnxruntime"),
                   help="run the PyTorch model or an exported ONNX file (default: onnxruntime for "
                        "an .onnx --model or --onnx FILE, else torch)")
    p.add_argument("--onnx", default=None, metavar="FILE",
                   help="ONNX file for --backend onnxruntime (same as --model FILE.onnx)")
    p.add_argument("--seed", type=int, default=0, help="seed of the PatchMatch noise (default: 0)")
    add_precision_option(p, default=None)
    add_filter_option(p)
    add_align_option(p)
    add_scale_option(p)
    p.add_argument("--video", nargs="+", default=None, metavar="VIDEO",
                   help="LEFT.mp4 RIGHT.mp4, or one SBS.mp4 with --side-by-side; writes <stem>_disp.mp4")
    p.add_argument("--side-by-side", action="store_true", help="--video is one side-by-side video")
    p.add_argument("--skip-existing", action="store_true",
                   help="skip pairs whose outputs all exist already (finish an interrupted run)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run on Ray Data: without ADDRESS a small local cluster, else join ADDRESS "
                        "(auto, head:6379, ray://head:10001); needs the 'distributed' extra")
    p.add_argument("--ray-workers", type=int, default=1, metavar="N",
                   help="model-holding Ray actors (one GPU each with --device cuda; default: 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)
    return p


def _save_options(args: argparse.Namespace, max_disp: float) -> Any:
    from ..inference.outputs import Calibration, parse_formats, read_calibration
    from ..inference.running import SaveOptions

    formats = parse_formats(args.format)
    calibration = None
    if args.depth:
        if args.calib is not None:
            if args.focal is not None or args.baseline is not None:
                raise DeepPrunerInputError("--depth: give either --calib or --focal/--baseline, not both")
            calibration = read_calibration(args.calib)
        elif args.focal is not None and args.baseline is not None:
            calibration = Calibration(focal=args.focal, baseline=args.baseline)
        else:
            raise DeepPrunerInputError("--depth: needs --focal F --baseline B, or --calib FILE")
    elif args.calib is not None or args.focal is not None or args.baseline is not None:
        raise DeepPrunerInputError("--focal/--baseline/--calib: only used with --depth")
    if args.ply and calibration is None:
        raise DeepPrunerInputError("--ply: needs depth (--depth with --focal/--baseline or --calib)")
    if args.ply_ascii and not args.ply:
        raise DeepPrunerInputError("--ply-ascii: only used with --ply")
    return SaveOptions(formats=formats, color=args.color, uncertainty=args.uncertainty,
                       calibration=calibration, ply=args.ply, ply_binary=not args.ply_ascii,
                       max_disp=max_disp)


def check_options(args: argparse.Namespace) -> None:
    """Refuse option combinations that would otherwise be silently ignored or meaningless."""
    if args.max_disp is not None and not (math.isfinite(args.max_disp) and args.max_disp > 0):
        raise DeepPrunerInputError(f"--max-disp: must be a positive finite number, got {args.max_disp}")
    if args.side_by_side and args.video is None:
        raise DeepPrunerInputError("--side-by-side: only used with --video SBS.mp4")
    from ..inference.loading import resolve_backend
    from ..inference.scaling import check_scale

    check_scale(args.scale)

    backend, _ = resolve_backend(args.model, args.backend, args.onnx)  # --onnx / --model x.onnx: onnxruntime
    if backend == "onnxruntime":
        # The ONNX file holds the weights and runs in float32: these options would be ignored.
        if args.model is not None and not str(args.model).lower().endswith(".onnx"):
            raise DeepPrunerInputError(
                f"--model {args.model}: a preset or PyTorch checkpoint cannot run with --backend "
                "onnxruntime; give the exported file with --onnx FILE")
        if args.preset is not None:
            raise DeepPrunerInputError("--preset: only used with --backend torch (the ONNX file fixes the model)")
        if args.precision is not None:
            raise DeepPrunerInputError("--precision: only used with --backend torch (ONNX runs in float32)")
        if args.random_weights:
            raise DeepPrunerInputError("--random-weights: only used with --backend torch (the ONNX file "
                                       "holds its weights)")
    elif args.onnx is not None:
        raise DeepPrunerInputError(f"--onnx {args.onnx}: only used with --backend onnxruntime")


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner predict``; returns the exit code."""
    from ..inference.loading import load_predictor
    from ..inference.pairs import check_pair_headers, find_pairs
    from ..inference.running import run_pairs
    from ..io import check_output_dir

    check_options(args)
    if args.video is None:
        if args.left is None or args.right is None:
            raise DeepPrunerInputError("predict: needs LEFT and RIGHT (or --video)")
        pairs = find_pairs(args.left, args.right)
        check_pair_headers(pairs)  # unreadable, mismatched or huge images: refused before the model loads
    else:
        if args.left is not None:
            raise DeepPrunerInputError("--video: LEFT/RIGHT images cannot be combined with --video")
        if len(args.video) > 2:
            raise DeepPrunerInputError("--video: takes LEFT.mp4 RIGHT.mp4 or one SBS.mp4")
    if args.ray is not None and args.video is not None:
        raise DeepPrunerInputError("--ray: not available with --video")
    if args.ray is None and args.ray_workers != 1:
        raise DeepPrunerInputError("--ray-workers: only used with --ray")
    # Options are checked before the (slow) model load so mistakes fail fast.
    options = _save_options(args, args.max_disp or 192.0)
    check_output_dir(args.output_dir, "-o/--output-dir")
    if args.ray is not None:
        # The driver needs only the config (pair checks, colour scale): the plain model on the CPU;
        # the Ray actors load the real one.
        predictor = load_predictor(args.model, args.preset, "cpu", args.backend, args.onnx, "exact",
                                   random_weights=args.random_weights, filter="none", align="off",
                                   scale=args.scale)
    else:
        predictor = load_predictor(args.model, args.preset, args.device, args.backend, args.onnx,
                                   args.precision or "auto", random_weights=args.random_weights,
                                   filter=args.filter, planes=args.planes, align=args.vertical_align, scale=args.scale)
    from ..inference.scaling import colour_settings

    colours = colour_settings(predictor, args.max_disp)  # with --scale, input pixels reach further
    options = dataclasses.replace(options, **colours)
    max_disp, stretch = colours["max_disp"], colours["stretch_color"]
    out_dir = Path(args.output_dir)
    progress = not args.quiet

    if args.video is not None:
        from ..inference.video import predict_video

        if not (args.format == "png16" and not args.depth and not args.color):
            print("deeppruner predict: note: --video writes colour-mapped MP4s; "
                  "--format/--color/--depth are ignored", file=sys.stderr)
        out_dir.mkdir(parents=True, exist_ok=True)
        right = args.video[1] if len(args.video) == 2 else None
        from ..inference.notes import prediction_notes

        with prediction_notes() as notes:
            summary = predict_video(predictor, out_dir / Path(args.video[0]).stem, args.video[0], right,
                                    args.side_by_side, max_disp, args.uncertainty, args.seed, progress,
                                    stretch_color=stretch)
        from ..inference.scaling import DisparityRangeNote

        for note in notes:  # --scale auto chose once, for every frame
            if isinstance(note, DisparityRangeNote):
                print(f"deeppruner predict: note: {note}", file=sys.stderr)
        per_frame = [n for n in notes if not isinstance(n, DisparityRangeNote)]
        if per_frame:  # one line for the video, not one per frame
            print(f"deeppruner predict: note: {len(per_frame)} of {summary.frames} frames; the first: "
                  f"{per_frame[0]}", file=sys.stderr)
        if progress:
            print(f"{summary.frames} frames at {summary.fps:g} fps -> "
                  + ", ".join(str(p) for p in summary.paths))
        return 0

    skipped = 0
    if args.skip_existing:
        from ..inference.distributed import pending_pairs

        todo = pending_pairs(pairs, out_dir, options)
        skipped, pairs = len(pairs) - len(todo), todo
    from ..inference.notes import PredictionNote
    from ..io import OutputRangeWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OutputRangeWarning)
        warnings.simplefilter("always", PredictionNote)
        if args.ray is not None:
            from ..inference.distributed import run_pairs_ray

            written = run_pairs_ray(pairs, out_dir, options, predictor, model=args.model, preset=args.preset,
                                    device=args.device, backend=args.backend, onnx=args.onnx,
                                    precision=args.precision or "auto", seed=args.seed, workers=args.ray_workers,
                                    address=args.ray, progress=progress,
                                    random_weights=args.random_weights, filter=args.filter, planes=args.planes,
                                    align=args.vertical_align, scale=args.scale)
        else:
            written = run_pairs(predictor, pairs, out_dir, options, seed=args.seed, device=args.device,
                                progress=progress)
    for w in caught:
        if issubclass(w.category, OutputRangeWarning):
            print(f"deeppruner predict: warning: {w.message}", file=sys.stderr)
        elif issubclass(w.category, PredictionNote):
            print(f"deeppruner predict: note: {w.message}", file=sys.stderr)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    if progress:
        note = f" ({skipped} skipped: outputs exist)" if args.skip_existing else ""
        print(f"{len(pairs)} pair(s) -> {len(written)} file(s) in {out_dir}{note}")
    return 0
