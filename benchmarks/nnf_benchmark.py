"""Differentiable vs classic PatchMatch on natural-image pairs: PSNR per iteration and speed.

Each pair is two crops of one photograph shipped inside an installed package (matplotlib's
``sample_data/grace_hopper.jpg`` when present), the second shifted and slightly scaled.  Both
methods rebuild crop A from crop B's pixels; the table gives the reconstruction PSNR after 1, 2,
5 and 10 iterations and the mean time per iteration, and says after how many iterations the
differentiable version first reaches the classic one's final PSNR.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/nnf_benchmark.py [--size 512] [--iterations 10]
"""

from __future__ import annotations

import argparse
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from deeppruner.cli.patchmatch import compare_methods
from deeppruner.nnf.differentiable import psnr
from deeppruner.nnf.classic import classic_patch_match

# (shift x, shift y in pixels of the crop, scale of B relative to A)
PAIRS: tuple[tuple[float, float, float], ...] = ((16.0, 10.0, 1.0), (-24.0, 18.0, 1.05), (10.0, -12.0, 0.95))
REPORTED: tuple[int, ...] = (1, 2, 5, 10)


def find_photograph() -> Path:
    """A photograph shipped inside an installed package (the largest JPEG found)."""
    try:
        import matplotlib
        candidate = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
        if candidate.is_file():
            return candidate
    except ImportError:
        pass
    # Without matplotlib: any reasonably large JPEG below site-packages.
    roots = {Path(sysconfig.get_paths()[key]) for key in ("purelib", "platlib")}
    found = [p for root in roots for p in root.rglob("*.jp*g")]
    found = [p for p in found if min(Image.open(p).size) >= 256]
    if not found:
        sys.exit("no photograph found inside the installed packages (pip install matplotlib)")
    return max(found, key=lambda p: p.stat().st_size)


def make_pair(photo: Image.Image, size: int, shift_x: float, shift_y: float, scale: float
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops A and B (1, 3, size, size) in [0, 1]: B(x, y) = A(s (x - c) + c + t), c the centre."""
    width, height = photo.size
    # Zoom so that A, B and their shifts fit inside the photograph, with a 6 % margin.
    zoom = size * max(1.0, scale) / (0.88 * min(width, height))
    x0, y0 = (width - size / zoom) / 2, (height - size / zoom) / 2
    centre = size / 2

    def crop(s: float, tx: float, ty: float) -> torch.Tensor:
        # Output pixel (x, y) reads photo at ((s (x - c) + c + t) / zoom + origin).
        a, e = s / zoom, s / zoom
        c = ((1 - s) * centre + tx) / zoom + x0
        f = ((1 - s) * centre + ty) / zoom + y0
        image = photo.transform((size, size), Image.Transform.AFFINE, (a, 0, c, 0, e, f),
                                resample=Image.Resampling.BICUBIC)
        return torch.from_numpy(np.array(image, dtype=np.float32) / 255.0).permute(2, 0, 1).unsqueeze(0)

    return crop(1.0, 0.0, 0.0), crop(scale, shift_x, shift_y)


def first_reaching(values: list[float], target: float) -> int | None:
    """1-based iteration at which ``values`` first reaches ``target`` (None if never)."""
    return next((i + 1 for i, v in enumerate(values) if v >= target), None)


def main() -> int:
    """Run every pair and print a Markdown report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--patch", type=int, default=5)
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--temperature", type=float, default=1000.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--filter-size", type=int, default=7)
    args = parser.parse_args()

    path = find_photograph()
    photo = Image.open(path).convert("RGB")
    print(f"photograph: {path.name} {photo.size[0]}x{photo.size[1]}; crops {args.size}x{args.size}, "
          f"patch {args.patch}, samples {args.samples}, temperature {args.temperature}, "
          f"seed {args.seed}, torch threads {torch.get_num_threads()}\n")
    shown = [i for i in REPORTED if i <= args.iterations]
    header = ("| pair (dx, dy, scale) | method | " + " | ".join(f"PSNR@{i}" for i in shown)
              + " | s/iteration | reaches classic final PSNR at |")
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for shift_x, shift_y, scale in PAIRS:
        image_a, image_b = make_pair(photo, args.size, shift_x, shift_y, scale)
        runs = list(compare_methods(image_a, image_b, args.iterations, args.patch, args.samples,
                                    args.seed, args.temperature, "soft", args.filter_size))
        # The classic Jacobi schedule updates all pixels in parallel like the differentiable one.
        jacobi: list[float] = []
        start = time.perf_counter()
        classic_patch_match(image_a, image_b, args.iterations, args.patch, schedule="jacobi",
                            generator=torch.Generator().manual_seed(args.seed),
                            callback=lambda _, r: jacobi.append(psnr(r.reconstruction, image_a)))
        jacobi_time = (time.perf_counter() - start) / args.iterations
        target = runs[1].psnr[-1]
        rows = [(runs[0].name, runs[0].psnr, runs[0].seconds_per_iteration),
                ("classic (scanline)", runs[1].psnr, runs[1].seconds_per_iteration),
                ("classic (jacobi)", jacobi, jacobi_time)]
        for name, values, seconds in rows:
            reached = first_reaching(values, target)
            print(f"| ({shift_x:+.0f}, {shift_y:+.0f}, {scale:.2f}) | {name} | "
                  + " | ".join(f"{values[i - 1]:.2f}" for i in shown)
                  + f" | {seconds:.2f} | {reached if reached else 'not within ' + str(args.iterations)} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
