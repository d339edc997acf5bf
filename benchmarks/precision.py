"""Accuracy cost of the optimised paths: disparity differences against the plain float32 model.

For each case (the two official fixtures: real image crops, non-trivial random weights; and the
packaged demo pair with an optional trained checkpoint) it runs the plain model, the optimised
float32 model and the optimised bfloat16 model on the same inputs and PatchMatch noise, and
prints the end-point error (mean |d - d_plain|, input pixels) and the share of pixels off by
more than 1 and 3 pixels; for the demo pair also each variant's EPE against its ground truth.  Usage::

    python benchmarks/precision.py [--weights runs/default/last.pt] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

import torch
import torch.nn.functional as F

from deeppruner import DeepPruner, DeepPrunerConfig
from deeppruner.network.model import load_model
from deeppruner.inference.optimize import optimize_for_inference
from deeppruner.network.weights import from_official_names

GOLDEN = Path(__file__).resolve().parents[2] / "shared" / "golden"


def compare(name: str, model: DeepPruner, left: torch.Tensor, right: torch.Tensor,
            noise: list[torch.Tensor] | None, truth: tuple[torch.Tensor, torch.Tensor] | None = None) -> list[str]:
    """Rows of the table for one model and input pair.

    ``truth`` (disparity, valid mask) at the top-right of the input adds each variant's EPE
    against the ground truth (the plain model's own row first).
    """
    variants = {"optimised fp32": optimize_for_inference(model),
                "optimised bf16": optimize_for_inference(model, dtype=torch.bfloat16)}

    def gt_epe(disparity: torch.Tensor) -> str:
        if truth is None:
            return f"{'-':>9}"
        gt, valid = truth
        crop = disparity[0, -gt.shape[0]:, :gt.shape[1]]
        return f"{(crop - gt).abs()[valid].mean().item():>9.3f}"

    with torch.inference_mode():
        plain = model(left, right, patch_match_noise=noise).disparity
        rows = [f"{name:<34} {'plain (exact)':<16} {'-':>8} {'-':>8} {'-':>8} {'-':>8} {gt_epe(plain)}"] \
            if truth is not None else []
        for label, fast in variants.items():
            out = fast(left, right, patch_match_noise=noise).disparity
            diff = (out - plain).abs()
            rows.append(f"{name:<34} {label:<16} {diff.mean().item():>8.4f} {100 * (diff > 1).float().mean().item():>8.3f} "
                        f"{100 * (diff > 3).float().mean().item():>8.3f} {diff.max().item():>8.2f} {gt_epe(out)}")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Print the comparison table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default=None, help="checkpoint for the demo-pair case (fast-kitti)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = [f"{'case':<34} {'variant':<16} {'EPE px':>8} {'>1px %':>8} {'>3px %':>8} {'max px':>8} {'EPE vs GT':>9}"]
    for file, preset in (("official_best_kitti_256x512_s0.pt", "best-kitti"),
                         ("official_fast_sceneflow_256x512_s0.pt", "fast-sceneflow")):
        data = torch.load(GOLDEN / file, weights_only=True)
        model = DeepPruner(DeepPrunerConfig.preset(preset)).eval()
        model.load_state_dict(from_official_names(data["state_dict"]))
        rows += compare(f"fixture {preset} 256x512", model, data["left"], data["right"], data["patch_match_noise"])
    from deeppruner.io import read_image

    model = load_model("fast-kitti", weights=args.weights)
    assets = resources.files("deeppruner") / "assets"
    left_rgb, right_rgb = (read_image(Path(str(assets / f"demo_{side}.png"))) for side in ("left", "right"))
    h, w = left_rgb.shape[:2]
    ph, pw = model.padded_size(h, w)
    left, right = (F.pad(model.prepare(img), (0, pw - w, ph - h, 0)) for img in (left_rgb, right_rgb))
    torch.manual_seed(0)
    noise = [torch.rand(1, 12, ph // 8, pw // 8)]
    from deeppruner.io import read_kitti_disparity

    gt, valid = read_kitti_disparity(Path(str(assets / "demo_disp_gt.png")))
    truth = (torch.from_numpy(gt), torch.from_numpy(valid))
    source = Path(args.weights if args.weights else model.weights_source).name
    rows += compare(f"demo fast-kitti {ph}x{pw} ({source})"[:34], model, left, right, noise, truth)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
