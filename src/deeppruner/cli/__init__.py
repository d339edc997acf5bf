"""The ``deeppruner`` command line: one sub-command per module of this package.

Each command module exposes ``add_parser(subparsers)``, which registers its arguments and sets
``func`` to a ``run(args) -> int`` callable.  Bad input raises
:class:`~deeppruner.errors.DeepPrunerInputError`; it is printed as one line on stderr and the
process exits with code 2.

The top of the dependency graph: may import every other package of ours; nothing imports it
(except ``deeppruner.__main__``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from ..errors import DeepPrunerInputError

COMMAND_MODULES: tuple[str, ...] = (
    "demo", "predict", "evaluate", "train", "average", "export", "benchmark", "patchmatch", "serve",
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every available sub-command."""
    parser = argparse.ArgumentParser(prog="deeppruner", description="DeepPruner stereo matching")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"deeppruner.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"deeppruner.cli.{name}":
                continue
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except DeepPrunerInputError as exc:
        print(f"deeppruner {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"deeppruner {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
