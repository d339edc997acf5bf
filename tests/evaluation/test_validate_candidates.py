"""The row differences of ``benchmarks/validate_candidates.py`` (no network runs here)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import load_script

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "validate_candidates.py"
validate_candidates = load_script("benchmarks/validate_candidates.py")


def _scored() -> list:
    a = {"epe": np.array([1.0, 2.0, 3.0]), "d1": np.array([10.0, 20.0, 30.0]), "bad2": np.array([5.0, 5.0, 5.0])}
    b = {"epe": np.array([0.5, 2.0, 2.5]), "d1": np.array([10.0, 19.0, 30.0]), "bad2": np.array([6.0, 4.0, 5.0])}
    return [("A alone, none", a), ("A + B, median", b), ("A + B, joint exp(-0.5)", a)]


def test_the_default_reference_is_the_first_median_row(capsys):
    rows = validate_candidates.difference_rows(_scored())
    assert [r["minus_reference"]["epe"]["mean"] for r in rows] == pytest.approx([1 / 3, 0.0, 1 / 3])
    # per-pair differences 0.5, 0, 0.5: standard error std(ddof=1) / sqrt(3)
    assert rows[0]["minus_reference"]["epe"]["se"] == pytest.approx(np.std([0.5, 0, 0.5], ddof=1) / math.sqrt(3))
    assert "(reference)" in capsys.readouterr().out.splitlines()[1]


def test_a_named_reference_changes_every_difference():
    rows = validate_candidates.difference_rows(_scored(), "A + B, joint exp(-0.5)")
    assert rows[1]["minus_reference"]["epe"]["mean"] == pytest.approx(-1 / 3)
    assert rows[1]["minus_reference"]["bad2"]["mean"] == pytest.approx(0.0)
    assert rows[0]["minus_reference"]["d1"] == {"mean": 0.0, "se": 0.0}
    assert rows[1]["epe"] == pytest.approx(5 / 3) and rows[1]["per_pair"]["d1"] == [10.0, 19.0, 30.0]


def test_an_unknown_reference_names_the_rows():
    with pytest.raises(ValueError, match="no row named 'nope'.*A \\+ B, median"):
        validate_candidates.difference_rows(_scored(), "nope")


def test_from_json_reads_back_what_json_wrote(tmp_path, capsys):
    rows = validate_candidates.difference_rows(_scored())
    path = tmp_path / "v.json"
    path.write_text(json.dumps({"version": 1, "rows": rows}))
    back = validate_candidates.rows_of_json(path)
    assert [n for n, _ in back] == [n for n, _ in _scored()]
    again = validate_candidates.difference_rows(back, "A alone, none")
    assert again[1]["minus_reference"]["epe"]["mean"] == pytest.approx(-1 / 3)


def test_the_cli_rejects_a_file_that_is_not_a_validation_json(tmp_path):
    bad = tmp_path / "notes.json"
    bad.write_text('{"rows": [{"name": "x"}]}')
    done = subprocess.run([sys.executable, str(_PATH), "--from-json", str(bad)],
                          check=False, capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and str(bad) in done.stderr and "per-pair" in done.stderr


@pytest.mark.parametrize(("name", "weights"), [("validation_s19_v1_100_joint_weights.json", [0.25, 0.5, 0.75]),
                                               ("validation_s22_v1_100_fast_candidate.json", [0.5]),
                                               ("validation_s24_v1_100_fast_f8a_restart.json", [])])
def test_row_names_are_the_rows_earlier_runs_wrote(name, weights):
    data = json.loads((_PATH.parent / "results" / name).read_text())
    expected = [row["name"] for row in data["rows"]]
    assert validate_candidates.row_names(list(data["best"]), list(data["fast"]), weights) == expected


def test_row_names_with_planes_follow_every_filtered_row():
    plain = validate_candidates.row_names(["a"], ["b"], [0.5], ["f"])
    planar = validate_candidates.row_names(["a"], ["b"], [0.5], ["f"], planes=True)
    assert [n for n in planar if not n.endswith(" + planes")] == plain
    filtered = [n for n in plain if not n.endswith(", none")]
    assert [n for n in planar if n.endswith(" + planes")] == [f"{n} + planes" for n in filtered]
    assert planar.index("Best a + Fast b, median + planes") == planar.index("Best a + Fast b, median") + 1


def test_the_cli_rejects_an_unknown_reference_before_running_any_network(tmp_path):
    # the files do not exist: reaching them would fail differently, so this proves the early check
    done = subprocess.run([sys.executable, str(_PATH), "--version", "1", "--cache", str(tmp_path),
                           "--best", f"b={tmp_path / 'b.pt'}", "--fast", f"f={tmp_path / 'f.pt'}",
                           "--joint-weights", "0.5", "--reference", "Best b + Fast f, joint exp(-0.25)"],
                          check=False, capture_output=True, text=True)
    assert done.returncode == 2
    assert "no row named 'Best b + Fast f, joint exp(-0.25)'" in done.stderr
    assert "Best b + Fast f, joint exp(-0.5)" in done.stderr and "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())


def test_the_sgm_candidates_maps_are_made_once_and_cached(tmp_path, monkeypatch):
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    samples = [SimpleNamespace(left=rng.integers(0, 256, (16, 40, 3), dtype=np.uint8),
                               right=rng.integers(0, 256, (16, 40, 3), dtype=np.uint8)) for _ in range(2)]
    d, u = validate_candidates.sgm_maps(samples, 1, tmp_path)
    assert d.shape == u.shape == (2, 16, 40)
    [cached] = list(tmp_path.glob("sgm*_v1_s1001_n2.npz"))
    from deeppruner.inference.fusing import sgm_candidate

    np.testing.assert_array_equal(d[1], sgm_candidate(samples[1].left, samples[1].right)[0])

    def refuse(*_):
        raise AssertionError("recomputed instead of read from the cache")

    monkeypatch.setattr(validate_candidates, "sgm_candidate", refuse)
    d2, u2 = validate_candidates.sgm_maps(samples, 1, tmp_path)
    np.testing.assert_array_equal(d2, d)
    np.testing.assert_array_equal(u2, u)
    assert cached.is_file()
