"""Operator profile of one optimised forward pass (the table the notes' "profile" numbers come from).

Usage::

    python benchmarks/profile_forward.py --model best-kitti [--height 384 --width 1248] [--threads 2]
        [--precision fp32|bf16|exact] [--rows 40]

Runs one warm-up pass, then profiles one pass with ``torch.profiler`` and prints the operators
grouped by input shape, sorted by self CPU time.
"""

from __future__ import annotations

import sys

import torch

from _args import model_parser

from deeppruner import DeepPruner, DeepPrunerConfig
from deeppruner.inference.precision import apply_precision


def main(argv: list[str] | None = None) -> int:
    """Print the profile table."""
    parser = model_parser(__doc__.splitlines()[0], model="best-kitti", width=1248, repeat=None)
    parser.add_argument("--precision", default="fp32", choices=("exact", "fp32", "bf16"))
    parser.add_argument("--rows", type=int, default=40)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = apply_precision(DeepPruner(DeepPrunerConfig.preset(args.model)).eval(), args.precision)
    height, width = model.padded_size(args.height, args.width)
    gen = torch.Generator().manual_seed(0)
    left, right = (torch.randn(1, 3, height, width, generator=gen) for _ in range(2))
    from torch.profiler import ProfilerActivity, profile

    with torch.inference_mode():
        model(left, right)
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            model(left, right)
    print(prof.key_averages(group_by_input_shape=True).table(
        sort_by="self_cpu_time_total", row_limit=args.rows, max_name_column_width=40, max_shapes_column_width=90))
    return 0


if __name__ == "__main__":
    sys.exit(main())
