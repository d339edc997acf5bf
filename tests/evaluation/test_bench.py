"""``deeppruner benchmark`` runs end to end at a tiny size and writes a complete JSON report."""

from __future__ import annotations

import json

import pytest
import torch

from deeppruner.network.baseline import FullRangeBaseline
from deeppruner.evaluation.bench import STAGES, BenchSpec, StageTimer, build_model, run_isolated
from deeppruner.cli import main
from deeppruner.network.config import DeepPrunerConfig


def test_benchmark_command_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["benchmark", "--model", "fast-kitti", "--height", "256", "--width", "256", "--repeat", "1",
                 "--warmup", "0", "--compare-plain", "--in-process", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    summary = report["summary"]
    assert summary["input"] == [256, 256]
    for key in ("speedup_vs_full_range", "speedup_vs_plain"):
        assert summary[key] > 0
    # In-process peak memory is growth over the process's resident set: after earlier tests in
    # the same process the heap may already hold enough freed memory (ratio 0.0).  Real peaks
    # are measured in fresh processes (test_isolated_worker_measures_memory).
    assert summary["memory_vs_full_range"] >= 0
    main_result, plain, baseline = report["results"]
    assert main_result["spec"]["network"] == "deeppruner" and not main_result["spec"]["plain"]
    assert plain["spec"]["plain"] and baseline["spec"]["network"] == "full-range"
    assert set(main_result["stages_s"]) == set(STAGES)
    assert set(baseline["stages_s"]) == {"feature_extraction", "cost_aggregation"}
    for result in report["results"]:
        assert len(result["times_s"]) == 1 and result["median_s"] > 0
    assert "patch_match_1" in capsys.readouterr().out


def test_isolated_worker_measures_memory():
    result = run_isolated(BenchSpec(preset="fast-kitti", height=256, width=256, repeat=1, warmup=0))
    assert result["peak_memory_mib"] > 0 and result["label"] == "fast-kitti deeppruner opt-fp32"


def test_bad_preset_is_an_input_error(capsys):
    assert main(["benchmark", "--model", "nope"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_stage_timer_and_baseline_shapes():
    timer = StageTimer()
    model = FullRangeBaseline(DeepPrunerConfig.preset("fast-kitti")).eval()
    model.register_stage_hook(timer.stage)
    with torch.inference_mode():
        disparity = model(torch.randn(1, 3, 256, 256), torch.randn(1, 3, 256, 256))
    assert disparity.shape == (1, 256, 256)
    assert set(timer.medians()) == {"feature_extraction", "cost_aggregation"}
    with pytest.raises(ValueError):
        build_model(BenchSpec(network="other"))


def test_benchmark_json_in_a_missing_folder_is_refused_before_measuring(tmp_path, capsys, monkeypatch):
    import deeppruner.evaluation.bench as bench

    monkeypatch.setattr(bench, "run_interleaved", lambda *a, **k: pytest.fail("measured before checking --json"))
    assert main(["benchmark", "--json", str(tmp_path / "nonexistent" / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deeppruner benchmark: error: ") and err.count("\n") == 1
    assert "nonexistent/x.json: cannot write --json: folder" in err
