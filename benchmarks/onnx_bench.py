"""ONNX Runtime vs PyTorch (plain and optimised) for one preset at one size, same inputs.

Exports the model with :func:`deeppruner.inference.export.export_onnx` (fixed size, noise as inputs),
then times an ONNX Runtime CPU session and the two PyTorch paths, alternating, and reports
the median times and the largest output difference.  Usage::

    python benchmarks/onnx_bench.py --model fast-kitti --height 384 --width 1280 --threads 2 --repeat 3
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from _args import model_parser

from deeppruner.network.model import RANDOM_WEIGHTS, default_weights_path, load_model
from deeppruner.inference.optimize import optimize_for_inference


def main(argv: list[str] | None = None) -> int:
    """Export, then time ONNX Runtime and PyTorch side by side."""
    args = model_parser(__doc__.splitlines()[0]).parse_args(argv)
    try:
        import onnxruntime as ort

        from deeppruner.inference.export import example_inputs, export_onnx
    except ImportError as exc:
        print(f"skipped: {exc}")
        return 0
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    # Speed does not depend on the weights: untrained ones for presets that ship none.
    model = load_model(args.model, None if default_weights_path(args.model) else RANDOM_WEIGHTS)
    inputs = example_inputs(model.config, args.height, args.width)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.onnx"
        start = time.perf_counter()
        export_onnx(model, path, args.height, args.width)
        print(f"export: {time.perf_counter() - start:.1f} s")
        options = ort.SessionOptions()
        options.intra_op_num_threads = args.threads
        options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    feeds = {i.name: t.numpy() for i, t in zip(session.get_inputs(), inputs)}
    fast = optimize_for_inference(model)

    def torch_run(m: torch.nn.Module) -> torch.Tensor:
        with torch.inference_mode():
            return m(inputs[0], inputs[1], patch_match_noise=list(inputs[2:])).disparity

    runs = {"onnxruntime": lambda: torch.from_numpy(session.run(["disparity"], feeds)[0]),
            "torch plain": lambda: torch_run(model), "torch optimised": lambda: torch_run(fast)}
    outputs = {name: fn() for name, fn in runs.items()}  # warm-up
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeat):
        for name, fn in runs.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    plain = outputs["torch plain"]
    print(f"{args.model} {args.height}x{args.width}, {args.threads} threads, {args.repeat} repeats")
    for name, ts in times.items():
        diff = (outputs[name] - plain).abs()
        print(f"{name:<16} median {statistics.median(ts):7.3f} s  (min {min(ts):.3f}, max {max(ts):.3f})  "
              f"vs plain: EPE {diff.mean().item():.5f} px, max {diff.max().item():.3f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
