"""``deeppruner average``: one weights file from the mean of several snapshots of a run."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import DeepPrunerInputError
from ..network.config import PRESETS


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``average`` and its options."""
    p = subparsers.add_parser(
        "average", help="average the weights of several snapshots of one run",
        description="Write the element-wise mean of the weights of several checkpoints of one "
                    "network (e.g. the --snapshot-every files of a training run) as one weights "
                    "file in our format, loadable with --model / --init.")
    p.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help="two or more checkpoint files")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="weights file to write")
    p.add_argument("--preset", default=None, choices=PRESETS,
                   help="network of checkpoints that do not store their configuration (official ones)")
    p.add_argument("--half", action="store_true", help="store float16 tensors (half the size)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``deeppruner average``; returns the exit code."""
    from ..io import check_output_file
    from ..network.config import DeepPrunerConfig
    from ..network.model import DeepPruner
    from ..network.weights import average_weights, checkpoint_config, load_weights, read_checkpoint, save_weights

    check_output_file(args.output, "-o/--output")
    first = args.checkpoints[0]
    if args.preset is not None:
        config = DeepPrunerConfig.preset(args.preset)
    else:
        config = checkpoint_config(read_checkpoint(first), first)
    if config is None:
        raise DeepPrunerInputError(f"{first}: the checkpoint stores no network configuration; pass --preset")
    model = DeepPruner(config)
    # The same strict checks (variant, keys, shapes) as loading any one of the files.
    load_weights(model, first, data={"state_dict": average_weights(args.checkpoints)})
    save_weights(model, args.output, half=args.half,
                 meta={"averaged": [str(p) for p in args.checkpoints]})
    print(f"wrote {args.output} (mean of {len(args.checkpoints)} checkpoints, DeepPruner-{config.variant})")
    return 0
