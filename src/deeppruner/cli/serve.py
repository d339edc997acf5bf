"""``deeppruner serve``: the model behind an HTTP API and a web page (see :mod:`deeppruner.serve`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import DEFAULT_MODEL
from .options import add_align_option, add_filter_option, add_precision_option, add_scale_option


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``serve`` and its options."""
    p = subparsers.add_parser(
        "serve", help="HTTP API and web page for disparity, uncertainty, depth and point clouds",
        description="Serve the model over HTTP (uvicorn): POST /v1/disparity, /v1/uncertainty, "
                    "/v1/depth, /v1/pointcloud with multipart fields 'left' and 'right'; GET /healthz; "
                    "a web page at /.  Needs the 'serve' extra.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default: 8000)")
    p.add_argument("--model", default=None, metavar="PRESET_OR_PATH",
                   help="preset name or checkpoint file; several joined by '+' keep each pixel from "
                        "the least uncertain (default: " + DEFAULT_MODEL + ")")
    p.add_argument("--preset", default=None, help="preset of a checkpoint given with --model")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    add_precision_option(p)
    add_filter_option(p)
    add_align_option(p)
    add_scale_option(p)
    p.add_argument("--max-queue", type=int, default=4, metavar="N",
                   help="requests that may wait behind the running one; more get 503 (default: 4)")
    p.add_argument("--max-pixels", type=int, default=2_000_000, metavar="N",
                   help="largest image (width x height) accepted; larger get 413 (default: 2000000)")
    p.add_argument("--max-body-mb", type=float, default=32.0, metavar="MB",
                   help="largest request body in MiB; larger get 413 (default: 32)")
    p.add_argument("--seed", type=int, default=0, help="seed of the PatchMatch noise (default: 0)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Load the model once and run the server until interrupted."""
    if not 0 < args.port < 65536:
        raise DeepPrunerInputError(f"--port: must be 1..65535, got {args.port}")
    if args.max_queue < 0:
        raise DeepPrunerInputError(f"--max-queue: must be >= 0, got {args.max_queue}")
    if args.max_pixels < 1:
        raise DeepPrunerInputError(f"--max-pixels: must be positive, got {args.max_pixels}")
    if not args.max_body_mb > 0:
        raise DeepPrunerInputError(f"--max-body-mb: must be positive, got {args.max_body_mb}")
    try:
        import uvicorn

        from ..serve.app import ServeSettings, create_app
    except ModuleNotFoundError as exc:
        raise DeepPrunerInputError(
            f"serve: needs the 'serve' extra (missing module {exc.name}); "
            "pip install 'deeppruner[serve]'") from None
    from ..inference.loading import load_predictor, model_label

    predictor = load_predictor(args.model, args.preset, args.device, "torch", None, args.precision,
                               filter=args.filter, planes=args.planes, align=args.vertical_align, scale=args.scale)
    precision = getattr(predictor, "precision", args.precision)  # auto resolved: bf16 or fp32
    settings = ServeSettings(model_name=model_label(args.model, args.preset), precision=precision,
                             filter=predictor.filter_name,
                             device=args.device, max_queue=args.max_queue, max_pixels=args.max_pixels,
                             max_body_bytes=int(args.max_body_mb * 2 ** 20), seed=args.seed)
    app = create_app(predictor, settings)
    print(f"deeppruner serve: {settings.model_name} ({settings.precision}) on http://{args.host}:{args.port}/",
          file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return 0
