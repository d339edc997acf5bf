"""One short device check for a session that has a GPU (never run here: no GPU was lent).

1. Correctness on CUDA: both official fixtures through the exact model on the GPU, every final
   output against the recorded one (max relative error, the fixtures' 1e-4 criterion), and the
   optimised fp32 model's mean disparity difference to the exact one.
2. Timing at 384x1248 on the GPU: Fast and Best, exact / fp32 / bf16, median of ``--repeat``
   passes after 3 warm-ups (CUDA events via ``torch.cuda.synchronize``), and the full-range
   baseline, printed as one table with ratios.

Usage on the device machine (from the repository root)::

    python benchmarks/gpu_check.py [--golden ../shared/golden] [--repeat 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from deeppruner import DeepPruner, DeepPrunerConfig
from deeppruner.network.baseline import FullRangeBaseline
from deeppruner.inference.optimize import optimize_for_inference
from deeppruner.network.weights import from_official_names

CASES = (("official_best_kitti_256x512_s0.pt", "best-kitti"), ("official_fast_sceneflow_256x512_s0.pt",
                                                               "fast-sceneflow"))


def rel_err(actual: torch.Tensor, expected: torch.Tensor) -> float:
    """Max abs error over max abs value."""
    expected = expected.float().cpu()
    return ((actual.float().cpu() - expected).abs().max() / expected.abs().max().clamp_min(1e-12)).item()


def check_fixtures(golden: Path) -> None:
    """Print each fixture's worst final-output error on CUDA."""
    for name, preset in CASES:
        data = torch.load(golden / name, weights_only=True)
        model = DeepPruner(DeepPrunerConfig.preset(preset)).eval()
        model.load_state_dict(from_official_names(data["state_dict"]))
        model = model.cuda()
        inputs = [data["left"].cuda(), data["right"].cuda()]
        noise = [n.cuda() for n in data["patch_match_noise"]]
        with torch.inference_mode():
            out = model(*inputs, patch_match_noise=noise)
            fast = optimize_for_inference(model)(*inputs, patch_match_noise=noise)
        expected = data["outputs"]
        final = expected.get("refined_disparity_1", expected["refined_disparity"])
        errors = {"disparity": rel_err(out.disparity, final),
                  "min_disparity": rel_err(out.min_disparity, expected["min_disparity"]),
                  "max_disparity": rel_err(out.max_disparity, expected["max_disparity"])}
        worst = max(errors.values())
        print(f"{preset}: exact on CUDA, max relative error {worst:.2e} ({'PASS' if worst < 1e-4 else 'FAIL'}) "
              f"{errors}; fp32 optimised vs exact: mean |diff| "
              f"{(fast.disparity - out.disparity).abs().mean().item():.4f} px", flush=True)


def time_model(model: torch.nn.Module, inputs: list[torch.Tensor], repeat: int) -> float:
    """Median seconds per forward after 3 warm-ups."""
    times = []
    with torch.inference_mode():
        for index in range(3 + repeat):
            torch.cuda.synchronize()
            start = time.perf_counter()
            model(*inputs)
            torch.cuda.synchronize()
            if index >= 3:
                times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    """Run both checks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--golden", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "golden")
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print("gpu_check: CUDA is not available on this machine", file=sys.stderr)
        return 2
    print(torch.cuda.get_device_name(0), flush=True)
    check_fixtures(args.golden)
    torch.backends.cudnn.benchmark = True
    for preset in ("fast-kitti", "best-kitti"):
        torch.manual_seed(0)
        config = DeepPrunerConfig.preset(preset)
        model = DeepPruner(config).eval().cuda()
        height, width = model.padded_size(384, 1248)
        inputs = [torch.randn(1, 3, height, width, device="cuda") for _ in range(2)]
        rows = {"exact": time_model(model, inputs, args.repeat),
                "fp32": time_model(optimize_for_inference(model), inputs, args.repeat),
                "bf16": time_model(optimize_for_inference(model, dtype=torch.bfloat16), inputs, args.repeat)}
        baseline = FullRangeBaseline(config).eval().cuda()
        full = time_model(optimize_for_inference(baseline), inputs, args.repeat)
        for label, seconds in rows.items():
            print(f"{preset} {height}x{width} {label:<5} {seconds * 1000:8.1f} ms  vs full range fp32 "
                  f"{full * 1000:.1f} ms: {full / seconds:.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
