"""The benchmarks' timing against a git revision: ``module_at`` and ``default_cost.py --against``."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from conftest import load_script

ROOT = Path(__file__).resolve().parents[2]


def test_default_cost_passes_its_other_options_on_and_reads_each_row_back():
    script = load_script("benchmarks/default_cost.py")
    argv = ["--models", "fast-kitti", "--against", "abc", "--rounds=2", "--repeats", "3", "--against=def"]
    assert script._child_argv(argv) == ["--models", "fast-kitti", "--repeats", "3"]
    row = script._ROW.match("best-kitti+fast-kitti --filter median            2.288 s   1.00x the first")
    assert row is not None and row.groups() == ("best-kitti+fast-kitti --filter median", "2.288")
    assert script._ROW.match("384x1248, 2 threads, bf16, median of 3 interleaved rounds") is None


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")
def test_module_at_imports_a_file_as_it_was_at_a_revision():
    args = load_script("benchmarks/_args.py")
    head = args.module_at("benchmarks/_args.py", "HEAD")
    assert head.__name__ == "_args_at_HEAD" and callable(head.module_at)
    with pytest.raises(subprocess.CalledProcessError):  # no such file at that revision
        args.module_at("benchmarks/no_such_script.py", "HEAD")
