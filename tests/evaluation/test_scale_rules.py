"""The rule scoring of ``benchmarks/scale_large_disparity.py`` (no network runs here)."""

import numpy as np
import pytest

from conftest import load_script
from deeppruner.inference.scaling import RangeEstimate

scale_large_disparity = load_script("benchmarks/scale_large_disparity.py")


def _rows() -> dict:
    # EPE, D1, bad-2 of three pairs at each fixed scale; pair k is best at scale 1, 0.75, 0.5
    return {1.0: [[1.0, 5.0, 6.0], [9.0, 30.0, 40.0], [20.0, 50.0, 60.0]],
            0.75: [[1.5, 6.0, 7.0], [2.0, 10.0, 12.0], [6.0, 20.0, 25.0]],
            0.5: [[2.5, 8.0, 9.0], [3.0, 12.0, 14.0], [4.0, 15.0, 18.0]]}


def test_each_rule_takes_each_pair_at_the_scale_it_picks(capsys):
    estimates = {95.0: [RangeEstimate(100.0, 0.9, 512.0), RangeEstimate(180.0, 0.9, 512.0),
                        RangeEstimate(240.0, 0.9, 512.0)]}
    out = scale_large_disparity.score_rules(_rows(), estimates, [144.0], [95.0], [None, 192.0])
    same, shrunk = out
    # reach 144 everywhere: 100 -> 1, 180 -> 0.75, 240 -> 0.5; a shrunk reach of 192 keeps 240 at 0.75
    assert same["chosen"] == {"1.0": 1, "0.75": 1, "0.5": 1} and same["shrunk_reach"] is None
    assert shrunk["chosen"] == {"1.0": 1, "0.75": 2} and shrunk["shrunk_reach"] == 192.0
    np.testing.assert_allclose(same["pairs"], [[1.0, 5.0, 6.0], [2.0, 10.0, 12.0], [4.0, 15.0, 18.0]])
    np.testing.assert_allclose(shrunk["epe"], (1.0 + 2.0 + 6.0) / 3)
    assert "minus reach 144 q95: +0.667" in capsys.readouterr().out  # (0 + 0 + 2) / 3, from the first rule


def test_a_rule_picking_a_scale_not_run_is_refused():
    estimates = {95.0: [RangeEstimate(400.0, 0.9, 512.0)]}  # 0.375 under reach 144
    with pytest.raises(SystemExit, match="add it to --scales"):
        scale_large_disparity.score_rules({s: v[:1] for s, v in _rows().items()}, estimates, [144.0], [95.0])
