"""Measure the Differentiable PatchMatch library defaults: filter size x temperature x score.

Pairs: 200x200 crops of matplotlib's ``sample_data/grace_hopper.jpg`` (grey-free RGB in [0, 1]);
B is the same photograph cropped ``(dx, dy)`` pixels away, so the true field is the constant
``(dx, dy)`` wherever the match lies inside B.  "Recovered" is the share of those interior
pixels (2 px patch margin) whose rounded offset is exactly ``(dx, dy)``; PSNR compares A with its
reconstruction from B over the same pixels.  10 iterations, 4 particles, soft mode, seed 0.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/nnf_defaults.py [--quick] [--grid-only] [--crops N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from deeppruner.nnf.differentiable import (dot_ssd_feature_pair, patch_features, patch_match_2d,
                                           ssd_feature_pair)

# (crop origin x, y of A in the photograph, true shift dx, dy)
CROPS: list[tuple[int, int, int, int]] = [(180, 120, 7, -5), (260, 250, -12, 9), (120, 280, 15, 11)]
SIZE = 200
PATCH = 5


def photograph() -> np.ndarray:
    """grace_hopper.jpg as float32 HxWx3 in [0, 1]."""
    import matplotlib

    path = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0


def make_pair(photo: np.ndarray, x0: int, y0: int, dx: int, dy: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A = photo[y0:, x0:], B = photo[y0 - dy:, x0 - dx:] (both SIZE x SIZE): A(x, y) = B(x + dx, y + dy)."""
    def crop(x: int, y: int) -> torch.Tensor:
        return torch.from_numpy(photo[y:y + SIZE, x:x + SIZE].copy()).permute(2, 0, 1).unsqueeze(0)
    return crop(x0, y0), crop(x0 - dx, y0 - dy)


def interior(dx: int, dy: int) -> torch.Tensor:
    """(SIZE, SIZE) mask of A's pixels whose true match lies inside B, 2 px from both borders."""
    r = PATCH // 2
    y, x = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing="ij")
    inside = lambda v: (v >= r) & (v < SIZE - r)  # noqa: E731
    return inside(x) & inside(y) & inside(x + dx) & inside(y + dy)


Features = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]

FEATURES: dict[str, Features] = {
    "raw patches (ssd_feature_pair)": lambda a, b: ssd_feature_pair(a, b, PATCH),
    "F.unfold": lambda a, b: (F.unfold(a, PATCH, padding=PATCH // 2).view(1, -1, SIZE, SIZE),
                              F.unfold(b, PATCH, padding=PATCH // 2).view(1, -1, SIZE, SIZE)),
    "normalised patches (patch_features)": lambda a, b: (patch_features(a, PATCH), patch_features(b, PATCH)),
    "old ssd_feature_pair ([a,1],[b,-|b|^2/2])": lambda a, b: dot_ssd_feature_pair(a, b, PATCH),
}


def measure(photo: np.ndarray, features: str, **options) -> tuple[float, float, float]:
    """Mean recovered share (%), mean PSNR (dB) and mean seconds over :data:`CROPS`."""
    recovered, psnrs, seconds = [], [], []
    for x0, y0, dx, dy in CROPS:
        a, b = make_pair(photo, x0, y0, dx, dy)
        fa, fb = FEATURES[features](a, b)
        start = time.perf_counter()
        with torch.no_grad():
            result = patch_match_2d(fa, fb, iterations=10, image_b=b, generator=torch.Generator().manual_seed(0),
                                    **options)
        seconds.append(time.perf_counter() - start)
        mask = interior(dx, dy)
        off = torch.round(result.offsets[0])
        recovered.append(100.0 * ((off[0] == dx) & (off[1] == dy))[mask].float().mean().item())
        mse = ((result.reconstruction[0] - a[0]) ** 2).mean(dim=0)[mask].mean().item()
        psnrs.append(10 * np.log10(1.0 / max(mse, 1e-12)))
    return float(np.mean(recovered)), float(np.mean(psnrs)), float(np.mean(seconds))


def main() -> None:
    """Print the before/after defaults and the grid as Markdown rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="defaults only, no grid")
    parser.add_argument("--grid-only", action="store_true", help="the grid only, not the defaults")
    parser.add_argument("--crops", type=int, default=3, help="use the first N crops (default all 3)")
    args = parser.parse_args()
    del CROPS[args.crops:]
    torch.set_num_threads(2)
    photo = photograph()
    rows: list[tuple[str, str, dict]] = [
        ("before: old defaults (dot, filter 3, T 100)", "old ssd_feature_pair ([a,1],[b,-|b|^2/2])",
         dict(score="dot", filter_size=3, temperature=100.0)),
        ("before: F.unfold, dot (old only score)", "F.unfold", dict(score="dot", filter_size=3, temperature=100.0)),
        ("after: defaults (no options)", "raw patches (ssd_feature_pair)", {}),
        ("after: F.unfold, defaults", "F.unfold", {}),
        ("after: F.unfold, score='cosine'", "F.unfold", dict(score="cosine")),
        ("after: normalised patches, score='dot'", "normalised patches (patch_features)", dict(score="dot")),
    ]
    if not args.quick:
        # The grid around the chosen defaults (one axis at a time; a full product is too slow on 2 cores).
        for fs, t in ((3, 1000.0), (5, 1000.0), (7, 1000.0), (7, 300.0), (7, 3000.0)):
            rows.append((f"grid ssd filter {fs} T {t:g}", "raw patches (ssd_feature_pair)",
                         dict(score="ssd", filter_size=fs, temperature=t)))
        for score, features, temperatures in (
                ("cosine", "raw patches (ssd_feature_pair)", (1000.0, 10000.0)),
                ("dot", "normalised patches (patch_features)", (100.0, 1000.0))):
            for t in temperatures:
                rows.append((f"grid {score} filter 7 T {t:g}", features,
                             dict(score=score, filter_size=7, temperature=t)))
        rows = rows[6:] if args.grid_only else rows
    print("| setting | features | recovered % | PSNR dB | s/run |")
    print("|---|---|---|---|---|")
    for label, features, options in rows:
        rec, db, sec = measure(photo, features, **options)
        print(f"| {label} | {features} | {rec:.1f} | {db:.1f} | {sec:.2f} |", flush=True)


if __name__ == "__main__":
    main()
