"""Command-line options and helpers shared by the scripts in this folder (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path

import numpy as np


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


def interleaved_median_seconds(runs: list[Callable[[], object]], repeats: int) -> list[float]:
    """The median wall time of each of ``runs`` over ``repeats`` rounds, each round calling every
    run once in turn (after one untimed warm-up call each): a VM whose speed drifts over minutes
    then slows every run alike instead of the ones timed last."""
    for run in runs:
        run()
    times: list[list[float]] = [[] for _ in runs]
    for _ in range(repeats):
        for run, spent in zip(runs, times):
            start = time.perf_counter()
            run()
            spent.append(time.perf_counter() - start)
    return [statistics.median(t) for t in times]


def median_seconds(run: Callable[[], object], repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``run``, after one untimed warm-up call."""
    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def paired_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean and standard error of the per-pair difference ``a - b`` (the same pairs in both)."""
    diff = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    se = float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else math.nan
    return float(diff.mean()), se


def module_at(path: str, revision: str) -> types.ModuleType:
    """The module at ``path`` (relative to the repository root) as it was at git ``revision``,
    imported under another name, for timing today's code against it in one run (``git show``,
    so a clone is needed).  Its own imports of the package resolve to today's modules."""
    root = Path(__file__).resolve().parent.parent
    source = subprocess.run(["git", "show", f"{revision}:{path}"], cwd=root, check=True, capture_output=True,
                            text=True).stdout
    module = types.ModuleType(f"{Path(path).stem}_at_{revision}")
    sys.modules[module.__name__] = module  # dataclasses look their module up while being made
    exec(compile(source, f"{path}@{revision}", "exec"), module.__dict__)
    return module
