"""``deeppruner patchmatch A.png B.png -o OUT``: dense correspondence between any two images.

Rebuilds A from B's pixels with the differentiable PatchMatch of :mod:`deeppruner.nnf` and, for
comparison, the classic PatchMatch of :mod:`deeppruner.nnf.classic`, and writes into OUT:

* ``reconstruction.png`` / ``reconstruction_classic.png``: A rebuilt from B,
* ``offsets.png`` / ``offsets_classic.png``: the offset fields in HSV flow colours (hue =
  direction, saturation = length relative to the longest offset of either field),
* ``psnr.csv``: reconstruction PSNR per iteration of both methods, and ``psnr.png``, the same as
  a plot when matplotlib is installed.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import DeepPrunerInputError
from ..nnf.differentiable import (DEFAULT_FILTER_SIZE, DEFAULT_TEMPERATURES, SCORES, NNFResult, patch_match_2d,
                                  psnr, ssd_feature_pair)
from ..nnf.classic import classic_patch_match

__all__ = ["add_parser", "run", "flow_to_color", "MethodRun", "compare_methods"]


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``patchmatch`` sub-command."""
    parser = subparsers.add_parser(
        "patchmatch", help="dense nearest-neighbour field between two images (differentiable vs classic PatchMatch)",
        description="Reconstruct image A from patches of image B with the differentiable PatchMatch "
                    "and the classic PatchMatch of Barnes et al. (2009), and compare them per iteration.")
    parser.add_argument("image_a", help="image to reconstruct")
    parser.add_argument("image_b", help="image whose patches are used (may differ in size)")
    parser.add_argument("-o", "--output", required=True, help="output folder (created if missing)")
    parser.add_argument("--iterations", type=int, default=5, help="PatchMatch iterations (default 5)")
    parser.add_argument("--patch", type=int, default=5, help="odd patch size k (default 5)")
    parser.add_argument("--samples", type=int, default=4,
                        help="particles per pixel of the differentiable version (default 4)")
    parser.add_argument("--score", choices=SCORES, default="ssd",
                        help="how the differentiable version compares the k x k pixel patches: ssd (minus "
                             "half the sum of squared differences, default), dot (inner product: favours "
                             "bright patches on raw pixels) or cosine (normalised inner product)")
    parser.add_argument("--temperature", type=float, default=None,
                        help="softmax temperature on the scores of images in [0, 1] (default: the measured "
                             "best of the score: "
                             + ", ".join(f"{k} {v:g}" for k, v in DEFAULT_TEMPERATURES.items()) + ")")
    parser.add_argument("--mode", choices=("soft", "hard"), default="soft",
                        help="evaluation of the differentiable version (default soft)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--filter-size", type=int, default=DEFAULT_FILTER_SIZE,
                        help="propagation neighbourhood of the differentiable version (odd, default "
                             f"{DEFAULT_FILTER_SIZE}, the best measured; benchmarks/NOTES_nnf.md)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run both PatchMatch versions on the pair and write the outputs; returns 0."""
    from ..io import read_image, write_image

    if args.iterations < 1:
        raise DeepPrunerInputError(f"--iterations must be at least 1, got {args.iterations}")
    if args.patch < 1 or args.patch % 2 == 0:
        raise DeepPrunerInputError(f"--patch must be a positive odd number, got {args.patch}")
    if args.filter_size < 1 or args.filter_size % 2 == 0:
        raise DeepPrunerInputError(f"--filter-size must be a positive odd number, got {args.filter_size}")
    if args.samples < 1:
        raise DeepPrunerInputError(f"--samples must be at least 1, got {args.samples}")
    if args.temperature is not None and not (math.isfinite(args.temperature) and args.temperature > 0):
        raise DeepPrunerInputError(f"--temperature must be a positive number, got {args.temperature:g}")
    image_a = _to_tensor(read_image(args.image_a))
    image_b = _to_tensor(read_image(args.image_b))
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise DeepPrunerInputError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)

    runs = compare_methods(image_a, image_b, args.iterations, args.patch, args.samples, args.seed,
                           args.temperature, args.mode, args.filter_size, args.score)
    longest = max(float(r.result.offsets.abs().max()) for r in runs) or 1.0
    for r, suffix in zip(runs, ("", "_classic")):
        write_image(out / f"reconstruction{suffix}.png", _to_uint8(r.result.reconstruction))
        write_image(out / f"offsets{suffix}.png", flow_to_color(r.result.offsets[0].numpy(), longest))
    _write_csv(out / "psnr.csv", runs)
    plotted = _plot(out / "psnr.png", runs)
    for r in runs:
        print(f"{r.name}: PSNR {r.psnr[-1]:.2f} dB after {len(r.psnr)} iterations, "
              f"{r.seconds_per_iteration:.3f} s/iteration")
    print(f"wrote {out}/reconstruction*.png, offsets*.png, psnr.csv"
          + (", psnr.png" if plotted else " (matplotlib not installed: no psnr.png, numbers in psnr.csv)"))
    return 0


@dataclass
class MethodRun:
    """One method's final result, PSNR after every iteration and mean time per iteration."""

    name: str
    result: NNFResult
    psnr: list[float] = field(default_factory=list)
    seconds_per_iteration: float = 0.0


def compare_methods(image_a: torch.Tensor, image_b: torch.Tensor, iterations: int, patch: int,
                    samples: int, seed: int, temperature: float | None = None, mode: str = "soft",
                    filter_size: int = DEFAULT_FILTER_SIZE, score: str = "ssd") -> tuple[MethodRun, MethodRun]:
    """Run the differentiable and the classic PatchMatch from A to B, both (1, C, H, W) in [0, 1].

    Both compare ``patch x patch`` pixel patches (:func:`~deeppruner.nnf.differentiable.ssd_feature_pair`):
    the classic one by SSD, the differentiable one by ``score`` (default ``"ssd"``; a ``None``
    temperature is that score's measured default).  The time per iteration excludes the PSNR bookkeeping
    of the callbacks but includes building the intermediate results they receive.
    """
    differentiable = MethodRun(f"differentiable ({mode}, {score})", result=None)  # type: ignore[arg-type]
    classic = MethodRun("classic", result=None)  # type: ignore[arg-type]

    def recorder(run: MethodRun):
        def callback(_: int, result: NNFResult) -> None:
            run.psnr.append(psnr(result.reconstruction, image_a))
        return callback

    with torch.no_grad():
        start = time.perf_counter()
        features_a, features_b = ssd_feature_pair(image_a, image_b, patch)
        differentiable.result = patch_match_2d(
            features_a, features_b, iterations, samples, temperature=temperature, mode=mode,
            image_b=image_b, filter_size=filter_size, generator=torch.Generator().manual_seed(seed),
            callback=recorder(differentiable), score=score)
        differentiable.seconds_per_iteration = (time.perf_counter() - start) / iterations
        start = time.perf_counter()
        classic.result = classic_patch_match(image_a, image_b, iterations, patch,
                                             generator=torch.Generator().manual_seed(seed),
                                             callback=recorder(classic))
        classic.seconds_per_iteration = (time.perf_counter() - start) / iterations
    return differentiable, classic


def flow_to_color(offsets: np.ndarray, max_magnitude: float | None = None) -> np.ndarray:
    """HSV colour coding of a (2, H, W) ``(dx, dy)`` field as an HxWx3 uint8 image.

    Hue is the direction (red = +x, then through yellow, green, ... counter-clockwise on screen),
    saturation the length relative to ``max_magnitude`` (default the field's longest offset),
    value 1, so the zero offset is white.
    """
    dx, dy = np.asarray(offsets[0], dtype=np.float64), np.asarray(offsets[1], dtype=np.float64)
    magnitude = np.hypot(dx, dy)
    limit = float(max_magnitude) if max_magnitude else float(magnitude.max()) or 1.0
    # Image y grows downwards; negate it so that hues turn counter-clockwise as seen on screen.
    hue = (np.arctan2(-dy, dx) / (2 * np.pi)) % 1.0
    saturation = np.clip(magnitude / limit, 0.0, 1.0)
    return _hsv_to_rgb(hue, saturation, np.ones_like(hue))


def _hsv_to_rgb(hue: np.ndarray, saturation: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Hue in [0, 1), saturation and value in [0, 1] -> HxWx3 uint8."""
    sector = hue * 6.0
    i = np.floor(sector).astype(np.int64) % 6
    f = sector - np.floor(sector)
    p = value * (1 - saturation)
    q = value * (1 - saturation * f)
    t = value * (1 - saturation * (1 - f))
    # Each of the six hue sectors takes (r, g, b) from a different arrangement of v, p, q, t.
    table = np.stack([
        np.stack([value, t, p], -1), np.stack([q, value, p], -1), np.stack([p, value, t], -1),
        np.stack([p, q, value], -1), np.stack([t, p, value], -1), np.stack([value, p, q], -1),
    ])
    rgb = np.take_along_axis(table, i[None, ..., None].repeat(3, -1), axis=0)[0]
    return np.round(rgb * 255).astype(np.uint8)


def _to_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(image, dtype=np.uint8)).permute(2, 0, 1).unsqueeze(0).float() / 255.0


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    return (image[0].clamp(0, 1) * 255).round().byte().permute(1, 2, 0).numpy()


def _write_csv(path: Path, runs: tuple[MethodRun, ...]) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["iteration"] + [f"psnr_{r.name.split()[0]}_db" for r in runs])
        for i in range(len(runs[0].psnr)):
            writer.writerow([i + 1] + [f"{r.psnr[i]:.4f}" for r in runs])


def _plot(path: Path, runs: tuple[MethodRun, ...]) -> bool:
    """PSNR against iteration as a PNG; False (nothing written) without matplotlib."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return False
    # A bare Figure on the Agg canvas: no pyplot global state, no display needed.
    figure = Figure(figsize=(5, 3.5))
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    for r in runs:
        axes.plot(range(1, len(r.psnr) + 1), r.psnr, marker="o", label=r.name)
    axes.set_xlabel("iteration")
    axes.set_ylabel("reconstruction PSNR (dB)")
    axes.grid(True, alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    return True

