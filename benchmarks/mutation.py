"""A small mutation tester: change one operator or constant at a time, run the fast tests.

mutmut 3 copies the project into ``mutants/`` and rewrites it with trampolines, which did
not fit the src layout, the tests' ``../shared/golden`` lookup and a 20-minute CPU budget;
this script does the classic thing instead.  For each target (a module, optionally limited
to some functions) every mutable AST node gets one mutant:

* arithmetic ``+ - * / // %`` swapped (``+``<->``-``, ``*``<->``/``, ``//``->``/``, ``%``->``*``),
* comparisons ``< <= > >= == !=`` swapped with their neighbour or negation,
* ``and``<->``or``, ``not x``->``x``, unary minus dropped,
* numeric constants ``c`` -> ``c + 1`` (and ``0.5`` -> ``1.5``; ``0`` -> ``1``), ``True``<->``False``,
* slice bounds ``a[x:]`` -> ``a[:x]``.

Each mutant is written over a private copy of ``src/`` and ``tests/`` (the checkout is never
touched); one worker process per target imports torch and pytest once and, per mutant, drops
the package from ``sys.modules`` and runs the target's tests with ``pytest.main`` (``-x``); a
mutant survives if the tests still pass.  Usage::

    python benchmarks/mutation.py --out benchmarks/results/mutation.txt [--only io] [--stride 2]
    python benchmarks/mutation.py --only io --ids 17 42     # rerun two mutants of a report

Each report line names its mutant ``#n`` (index among all the target's mutants, stable while
the source is unchanged).  ``OMP_NUM_THREADS`` is passed on (default 2).
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import copy
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Target:
    """A module to mutate, the functions to limit it to (None: all) and its fast tests."""

    name: str
    path: str
    functions: tuple[str, ...] | None
    tests: tuple[str, ...]
    stride: int = 1  # run every stride-th mutant (CPU budget); the report says how many ran


_MODEL_TESTS = tuple(f"tests/network/test_model.py::{name}" for name in (
    # Fast ones first: with -x most mutants die in the first second.
    "test_padded_size_rounds_up_to_the_multiple_and_the_minimum",
    "test_to_full_resolution_doubles_until_the_width_on_non_square_maps",
    "test_predict_noise_comes_from_the_seed_unless_given",
    "test_forward_and_prepare_refuse_what_is_not_rgb",
    "test_predict_pads_top_right_and_crops_bottom_left",
    "test_predict_rejects_mismatched_sizes",
    "test_bad_sizes_and_noise_rejected",
    "test_predict_crop_matches_padded_forward",
    "test_predict_of_an_odd_size_equals_the_network_on_the_padded_image"))

TARGETS = (
    Target("model", "src/deeppruner/network/model.py",
           ("padded_size", "prepare", "predict", "_check_input", "uncertainty", "_to_full_resolution"),
           _MODEL_TESTS),
    # Since the duplicate clean-up, the pad / crop / input checks shared by DeepPruner and PSMNet
    # live here (PaddedPredictor); the model target keeps what stayed in model.py.
    Target("prediction", "src/deeppruner/network/prediction.py", None, _MODEL_TESTS),
    Target("config", "src/deeppruner/network/config.py", ("padded_size", "size_multiple", "min_size", "scale"),
           ("tests/network/test_model.py", "-k", "padded")),
    Target("metrics", "src/deeppruner/evaluation/metrics.py", None, ("tests/evaluation/test_metrics.py",)),
    # The readers/writers (PFM, KITTI PNG, depth PNG, images) live in io/__init__.py, the atomic
    # writes and output checks in io/files.py.  The fuzz file's predict-through-the-CLI test
    # (9 s, loads a model) is left out; its reader-level tests are in.
    Target("io", "src/deeppruner/io/__init__.py", None,
           ("tests/test_io.py", "tests/test_io_fuzz.py", "-k", "not through_predict")),
    Target("io-files", "src/deeppruner/io/files.py", None,
           ("tests/test_io.py", "tests/test_io_fuzz.py", "-k", "not through_predict")),
    Target("crop", "src/deeppruner/data/torch_dataset.py", ("_crop", "__getitem__"),
           ("tests/data/test_data.py", "-k", "adapter")),
    Target("losses", "src/deeppruner/network/losses.py", None,
           ("tests/network/test_losses.py", "tests/network/test_model.py", "-k", "loss and not gradient and not masks")),
)

_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
        ast.FloorDiv: ast.Div, ast.Mod: ast.Mult, ast.Pow: ast.Mult}
_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
        ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}


def _mutable(node: ast.AST) -> str | None:
    """A description of the mutation ``node`` takes, or None."""
    if isinstance(node, ast.BinOp) and type(node.op) in _BIN:
        return f"{type(node.op).__name__} -> {_BIN[type(node.op)].__name__}"
    if isinstance(node, ast.Compare) and type(node.ops[0]) in _CMP:
        return f"{type(node.ops[0]).__name__} -> {_CMP[type(node.ops[0])].__name__}"
    if isinstance(node, ast.BoolOp):
        return "and <-> or"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        return f"drop {type(node.op).__name__}"
    if isinstance(node, ast.Constant) and type(node.value) in (int, float, bool):
        return f"constant {node.value!r}"
    if isinstance(node, ast.Slice) and (node.lower is None) != (node.upper is None) and node.step is None:
        return "slice [x:] <-> [:x]"
    return None


def _apply(node: ast.AST) -> ast.AST:
    """The mutated copy of ``node``."""
    new = copy.deepcopy(node)
    if isinstance(new, ast.BinOp):
        new.op = _BIN[type(new.op)]()
    elif isinstance(new, ast.Compare):
        new.ops[0] = _CMP[type(new.ops[0])]()
    elif isinstance(new, ast.BoolOp):
        new.op = ast.Or() if isinstance(new.op, ast.And) else ast.And()
    elif isinstance(new, ast.UnaryOp):
        return new.operand
    elif isinstance(new, ast.Constant):
        v = new.value
        new.value = (not v) if isinstance(v, bool) else v + 1
    elif isinstance(new, ast.Slice):
        new.lower, new.upper = new.upper, new.lower
    return new


def _scopes(tree: ast.Module, functions: tuple[str, ...] | None) -> list[ast.AST]:
    if functions is None:
        return [n for n in tree.body if not isinstance(n, (ast.Import, ast.ImportFrom))
                and not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            and n.name in functions]


def _is_docstring(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    parent = parents.get(node)
    return isinstance(parent, ast.Expr) and isinstance(node, ast.Constant)


def mutants(source: str, functions: tuple[str, ...] | None) -> list[tuple[int, str, str]]:
    """(line, description, mutated source) for every mutable node in the scopes."""
    tree = ast.parse(source)
    parents = {child: parent for parent in ast.walk(tree) for child in ast.iter_child_nodes(parent)}
    seen: set[int] = set()
    sites: list[ast.AST] = []
    for scope in _scopes(tree, functions):
        for node in ast.walk(scope):
            # Skip annotations and default-argument types: not behaviour.
            if id(node) in seen or _is_docstring(node, parents) or isinstance(parents.get(node), ast.arg):
                continue
            seen.add(id(node))
            if _mutable(node) is not None:
                sites.append(node)
    out = []
    for site in sites:
        parent = parents[site]
        replacement = _apply(site)
        for field, value in ast.iter_fields(parent):
            if value is site:
                setattr(parent, field, replacement)
                text = ast.unparse(tree)
                setattr(parent, field, site)
                break
            if isinstance(value, list) and any(v is site for v in value):
                i = next(i for i, v in enumerate(value) if v is site)
                value[i] = replacement
                text = ast.unparse(tree)
                value[i] = site
                break
        else:
            continue
        out.append((site.lineno, _mutable(site) or "", text))
    return out


class _Timeout(BaseException):
    """A mutant's tests ran past the time allowed (five times the baseline, at least 60 s)."""


def _worker(target_name: str, work: Path, stride: int | None, ids: list[int] | None) -> int:
    """Run every mutant of one target in this process (torch and pytest imported once).

    Before each test run the package and test modules are dropped from ``sys.modules`` so the
    mutated file is imported afresh.  Prints ``KILLED``/``SURVIVED`` lines for the parent.
    """
    import pytest

    target = next(t for t in TARGETS if t.name == target_name)
    path = work / target.path
    original = path.read_text(encoding="utf-8")
    args = ["-q", "-x", "-p", "no:cacheprovider", "-p", "no:randomly", *target.tests]

    def run_tests() -> int:
        for name in [m for m in sys.modules if m.startswith(("deeppruner", "conftest", "test_"))
                     or m.startswith(("tests.", "cli.", "network.", "data.", "evaluation."))]:
            del sys.modules[name]
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):
            return int(pytest.main(args))

    os.chdir(work)
    sys.dont_write_bytecode = True
    for cache in work.rglob("__pycache__"):
        shutil.rmtree(cache)
    sys.path.insert(0, str(work / "src"))
    # A mutant can turn a loop into an endless one (``while d.shape[-1] < w`` -> ``shape[1]``
    # upsamples until memory runs out: the kernel's OOM killer then picks a process, maybe not
    # this one).  Cap the address space so it is a MemoryError here, and time each run out.
    cap = int(float(os.environ.get("MUTATION_MEM_GB", "6")) * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    began = time.perf_counter()
    if run_tests() != 0:
        print(f"BASELINE-FAILS {target.name}", flush=True)
        return 1
    allowed = max(60, int(5 * (time.perf_counter() - began)))

    def out_of_time(signum, frame):
        raise _Timeout(f"over {allowed} s")

    signal.signal(signal.SIGALRM, out_of_time)
    every = list(enumerate(mutants(original, target.functions)))
    chosen = [every[i] for i in ids] if ids else every[::stride or target.stride]
    print(f"TOTAL {len(every)}", flush=True)
    for index, (line, what, text) in chosen:
        path.write_text(text, encoding="utf-8")
        how = ""
        signal.alarm(allowed)
        try:
            dead = run_tests() != 0
        except BaseException as exc:  # noqa: BLE001 - a mutant that breaks the import kills itself
            dead, how = True, f" ({type(exc).__name__})"
        finally:
            signal.alarm(0)
            path.write_text(original, encoding="utf-8")
        code = original.splitlines()[line - 1].strip()
        print(f"{'KILLED' if dead else 'SURVIVED'} #{index} {target.path}:{line}: {what}: {code}{how}", flush=True)
    stale = sorted(str(p.relative_to(work)) for p in work.rglob("*.pyc"))
    if stale:  # the no-bytecode guarantee the results rely on
        print(f"BYTECODE-WRITTEN {stale[:5]}", flush=True)
        return 1
    return 0


def run_target(target: Target, work: Path, timeout: float, log, stride: int | None = None,
               ids: list[int] | None = None) -> tuple[int, list[str], int]:
    """Run the mutants of ``target`` in one worker process; returns (killed, survivors, total).

    ``ids`` (mutant indices as the report prints them, ``#n``) or else every ``stride``-th.
    """
    # No bytecode: a mutant of the same length written within the same second as the file it
    # replaces would otherwise be run from the stale .pyc (the cache checks mtime and size).
    env = dict(os.environ, PYTHONPATH=str(work / "src"), PYTHONDONTWRITEBYTECODE="1",
               OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2"))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", target.name, "--work", str(work)]
    if stride:
        cmd += ["--stride", str(stride)]
    if ids:
        cmd += ["--ids", *map(str, ids)]
    # Stream the worker's lines (progress on stderr) so a crash still leaves what it had done.
    lines: list[str] = []
    with tempfile.TemporaryFile("w+") as errors, \
            subprocess.Popen(cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=errors, text=True) as proc:
        deadline = time.monotonic() + timeout
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            print(f"[{target.name}] {lines[-1]}", file=sys.stderr, flush=True)
            if time.monotonic() > deadline:
                proc.kill()
                break
        code = proc.wait()
        errors.seek(0)
        err = errors.read()
    if any(line.startswith(("BASELINE-FAILS", "BYTECODE-WRITTEN")) for line in lines) or code != 0:
        raise SystemExit(f"{target.name}: worker failed (exit {code}):\n" + "\n".join(lines[-20:])
                         + f"\n{err[-2000:]}")
    total = next(int(line.split()[1]) for line in lines if line.startswith("TOTAL "))
    killed = sum(line.startswith("KILLED ") for line in lines)
    survivors = [line.removeprefix("SURVIVED ") for line in lines if line.startswith("SURVIVED ")]
    for s in survivors:
        print(f"  SURVIVED {s}", file=log, flush=True)
    print(f"{target.name}: {killed + len(survivors)} of {total} mutants, {killed} killed, "
          f"{len(survivors)} survived", file=log, flush=True)
    return killed, survivors, total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="target names to run")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per target")
    parser.add_argument("--out", default=None, help="also write the report here")
    parser.add_argument("--stride", type=int, default=None, help="run every n-th mutant (default: the target's)")
    parser.add_argument("--ids", type=int, nargs="*", default=None,
                        help="run only these mutants (the #n of a report; needs one --only target)")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--work", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return _worker(args.worker, Path(args.work), args.stride, args.ids)
    targets = [t for t in TARGETS if args.only is None or t.name in args.only]
    if args.ids and len(targets) != 1:
        parser.error("--ids needs exactly one --only target")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="deeppruner-mutation-") as tmp:
        work = Path(tmp)
        shutil.copytree(ROOT / "src", work / "src", ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
        shutil.copytree(ROOT / "tests", work / "tests", ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(ROOT / "pyproject.toml", work / "pyproject.toml")
        lines: list[str] = []
        for target in targets:
            began = time.perf_counter()
            killed, survivors, total = run_target(target, work, args.timeout, sys.stdout, args.stride, args.ids)
            lines.append(f"{target.name}: {killed + len(survivors)} of {total} mutants, {killed} killed, "
                         f"{len(survivors)} survived ({time.perf_counter() - began:.0f} s)")
            lines += [f"  {s}" for s in survivors]
    lines.append(f"total {time.perf_counter() - start:.0f} s")
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out:
        Path(args.out).write_text(report, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
