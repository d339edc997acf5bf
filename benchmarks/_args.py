"""Command-line options shared by the scripts in this folder (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable


def model_parser(description: str, model: str = "fast-kitti", width: int = 1280,
                 repeat: int | None = 3) -> argparse.ArgumentParser:
    """A parser with ``--model --height --width --threads`` (and ``--repeat`` unless None)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--model", default=model, help=f"preset (default: {model})")
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=width)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    if repeat is not None:
        parser.add_argument("--repeat", type=int, default=repeat, help=f"timed passes (default {repeat})")
    return parser


def size_parser(description: str, repeats: int) -> argparse.ArgumentParser:
    """A parser with ``--size H W`` (default 384 1248), ``--threads`` (2) and ``--repeats``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--size", type=int, nargs=2, default=[384, 1248], metavar=("H", "W"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=repeats)
    return parser


def median_seconds(run: Callable[[], object], repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``run``, after one untimed warm-up call."""
    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)
