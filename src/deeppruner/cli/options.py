"""Options shared by several sub-commands of the ``deeppruner`` command line."""

from __future__ import annotations

from typing import Any


def add_random_weights_option(parser: Any) -> None:
    """``--random-weights``: run a preset that ships no trained weights with untrained ones."""
    parser.add_argument("--random-weights", action="store_true",
                        help="use untrained (seeded random) weights for a preset that ships no "
                             "trained ones, e.g. to time it; its disparities are meaningless")


def add_precision_option(parser: Any, default: str | None = "auto") -> None:
    """The ``--precision`` option shared by predict, evaluate and demo.

    ``default=None`` lets a command tell an explicit ``--precision`` from the default (auto).
    """
    parser.add_argument("--precision", default=default, choices=("auto", "exact", "fp32", "bf16"),
                        help="auto (default): bf16 on CPUs with AVX512-BF16 / AMX, else fp32 "
                             "(deeppruner.inference.DEFAULT_PRECISION); "
                             "exact: the official code's float operations (equal to the reference "
                             "fixtures); fp32: optimised float32 kernels, the same up to "
                             "rounding (about 1.7-2x faster on a CPU); bf16: bfloat16 convolutions, "
                             "about 3x faster again on CPUs with AMX / AVX512-BF16, slightly "
                             "different outputs")


def add_align_option(parser: Any) -> None:
    """The ``--vertical-align`` option shared by predict, evaluate, demo and serve."""
    from ..inference.alignment import ALIGN_MODES

    parser.add_argument("--vertical-align", default="auto", choices=ALIGN_MODES,
                        help="auto (default): after predicting, measure how far the right view is "
                             "vertically off the left (an offset, a rotation, a vertical scale, from "
                             "the disparity map) and, at 0.5 px or more anywhere in the image, "
                             "resample the right image's rows and predict again (up to twice; a "
                             "note says so); a well-rectified pair costs one estimate; off: use the "
                             "pair as given (deeppruner.inference.alignment)")


def add_scale_option(parser: Any) -> None:
    """The ``--scale`` option shared by predict, evaluate, demo and serve."""
    from ..inference.scaling import parse_scale

    parser.add_argument("--scale", type=parse_scale, default="auto", metavar="S",
                        help="run on both images resized by S (0 < S <= 1) and bring the "
                             "maps back to the input size, in input pixels: for large photographs, whose "
                             "near points lie beyond what the networks match well (trained to 128 px, "
                             "searching 192; S = 0.5 doubles both) and which need more memory and time "
                             "(about S^2 of it); auto (default): per pair, a classical probe (SGM on the images "
                             "shrunk to 384 px wide, about 1 %% of a prediction's time) reads how far its disparities reach "
                             "and the largest of 1, 3/4, 1/2, 3/8, 1/4, 3/16, 1/8 that brings 95 %% of "
                             "them within 144 px (at 1) or 192 px (below 1) is used (a note says so when below 1; a "
                             "pair within 144 px runs unchanged, as with S = 1)")


def add_filter_option(parser: Any) -> None:
    """The ``--filter`` and ``--planes`` options shared by predict, evaluate, demo and serve."""
    from ..inference.planes import PLANE_MODES
    from ..inference.predictor import DEFAULT_FILTER, FILTERS

    parser.add_argument("--filter", default=DEFAULT_FILTER, choices=FILTERS,
                        help="auto (default): fusion for the default model (the embedded "
                             "best-kitti+fast-kitti), median for any other; "
                             "median: edge-aware weighted median of the disparity, guided "
                             "by the left image and the uncertainty (deeppruner.inference.filtering; sharper "
                             "depth edges, fewer outliers; 1.2-1.7 s at 384x1248 on 2 CPU cores); "
                             "joint: for a '+'-combined model, the same filter over every network's map "
                             "at once instead of the per-pixel pick, the embedded Best's values weighted "
                             "exp(-0.5) (better on synthetic outdoor-like scenes, mixed on indoor-like "
                             "ones; about 1.3x the filter's time); "
                             "fusion: median, then a small network trained on synthetic pairs that "
                             "chooses per pixel among the filtered map and each network's own "
                             "(deeppruner.inference.fusing; the embedded pair only); "
                             "none: the network's own map (as the official code gives it)")
    parser.add_argument("--planes", default="auto", choices=PLANE_MODES,
                        help="auto (default): after any --filter but none, every weakly textured region "
                             "of the left image (a wall, a floor: no pixel-to-pixel change of 3 grey levels "
                             "or more, or of 1.25 times the image's estimated noise where that is more; at "
                             "least 0.3 %% of the image) whose map at least half lies within 2 px of one plane "
                             "moves onto that plane, or onto a second one fitted to the rest where that holds "
                             "a tenth of the region, whichever is nearer (RANSAC on the pixels whose match "
                             "lies inside the right image; deeppruner.inference.planes; about 0.04 s at "
                             "256x512, 0.18 s at 384x1248), then the whole map takes a small "
                             "colour-weighted median over a 9x9 window (FINAL_MEDIAN; 0.11-0.15 s at "
                             "256x512, 0.46-0.47 s at 384x1248); off: skip both")
