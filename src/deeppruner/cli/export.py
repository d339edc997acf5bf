"""``deeppruner export``: write a model as ONNX or TorchScript (see :mod:`deeppruner.inference.export`)."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_PRESET
from .options import add_random_weights_option


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``export`` and its options."""
    p = subparsers.add_parser(
        "export", help="export a model to ONNX or TorchScript",
        description="Export a model for a fixed input size. The graph takes normalised left/right "
                    "images plus the PatchMatch noise tensors (noise1, and noise2 for *-sceneflow) "
                    "and returns disparity and uncertainty; see deeppruner.inference.export.")
    p.add_argument("--model", default=None, metavar="PRESET_OR_PATH",
                   help="preset name or checkpoint file (default: " + DEFAULT_PRESET + ")")
    p.add_argument("--preset", default=None, help="preset of a checkpoint given with --model")
    add_random_weights_option(p)
    p.add_argument("--format", default="onnx", choices=("onnx", "torchscript"),
                   help="onnx (default) or torchscript")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="file to write")
    p.add_argument("--height", type=int, default=384, help="input height (rounded up to the network size)")
    p.add_argument("--width", type=int, default=1248, help="input width (rounded up to the network size)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner export``; returns the exit code."""
    from ..inference.combine import split_model_spec
    from ..inference.export import export_model
    from ..inference.loading import load_predictor
    from ..inference.predictor import TorchPredictor
    from ..io import check_output_file

    check_output_file(args.output, "-o/--output")
    if len(split_model_spec(args.model)) > 1:
        raise DeepPrunerInputError(f"--model {args.model}: export writes one network; export each "
                                   "of the '+'-joined models on its own")
    # One network: without --model or --preset, the default preset (not the predictor's pair).
    model = args.model if args.model is not None or args.preset is not None else DEFAULT_PRESET
    # Export traces the model with the reference float operations.
    predictor = load_predictor(model, args.preset, precision="exact", random_weights=args.random_weights,
                               filter="none", align="off", scale=1.0)
    assert isinstance(predictor, TorchPredictor)
    height, width = predictor.config.padded_size(args.height, args.width)
    path = export_model(predictor.model, args.output, args.format, args.height, args.width)
    print(f"wrote {path} ({args.format}, input {width}x{height} (width x height), weights {predictor.weights_source})")
    return 0
