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


def test_benchmark_compares_psmnet_with_roofline_and_precision(tmp_path, capsys):
    from deeppruner.inference import DEFAULT_PRECISION

    out = tmp_path / "bench.json"
    code = main(["benchmark", "--model", "fast-kitti", "--compare", "psmnet", "--height", "256", "--width", "256",
                 "--repeat", "1", "--warmup", "0", "--no-baseline", "--in-process", "--roofline",
                 "--json", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert f"precision: auto -> {DEFAULT_PRECISION}" in text and "measured peaks" in text
    report = json.loads(out.read_text())
    summary = report["summary"]
    assert summary["precision"] == summary["default_precision"] == DEFAULT_PRECISION
    assert summary["per_network"]["fast-kitti"]["speedup_vs_psmnet"] > 0
    assert {"gemm_fp32", "conv3x3_fp32"} <= set(summary["peaks_flops"])
    fast, psmnet = report["results"]
    assert psmnet["label"] == f"psmnet opt-{DEFAULT_PRECISION}"
    assert set(psmnet["stages_s"]) == {"feature_extraction", "cost_volume", "cost_aggregation", "regression"}
    assert psmnet["stage_flops"]["cost_aggregation"] > fast["stage_flops"]["cost_aggregation"] > 0
    assert [row["stage"] for row in fast["roofline"]][-1] == "total"


def test_stage_flops_are_the_convolution_shapes():
    from deeppruner.evaluation.roofline import count_stage_flops

    model = FullRangeBaseline(DeepPrunerConfig.preset("fast-kitti")).eval()
    total = 0

    def hook(module, inputs, output):
        nonlocal total
        if isinstance(module, torch.nn.Conv2d):
            total += 2 * output.numel() * module.in_channels // module.groups * module.kernel_size[0] \
                * module.kernel_size[1]

    handles = [m.register_forward_hook(hook) for m in model.feature_extraction.modules()]
    x = torch.randn(1, 3, 256, 256)
    flops = count_stage_flops(model, x, x)
    for h in handles:
        h.remove()
    assert flops["feature_extraction"] == total > 0


def test_bad_compare_is_an_input_error(capsys):
    assert main(["benchmark", "--compare", "nope"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_benchmark_json_in_a_missing_folder_is_refused_before_measuring(tmp_path, capsys, monkeypatch):
    import deeppruner.evaluation.bench as bench

    monkeypatch.setattr(bench, "run_interleaved", lambda *a, **k: pytest.fail("measured before checking --json"))
    assert main(["benchmark", "--json", str(tmp_path / "nonexistent" / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deeppruner benchmark: error: ") and err.count("\n") == 1
    assert "nonexistent/x.json: cannot write --json: folder" in err


def test_compare_plain_also_times_plain_psmnet_and_reports_both_ratios(tmp_path, monkeypatch):
    """``--compare-plain`` adds plain PSMNet (the official code's stand-in); each ratio uses its own PSMNet."""
    import dataclasses

    import deeppruner.evaluation.bench as bench

    seconds = {("fast-kitti", "deeppruner", False): 1.0, ("fast-kitti", "deeppruner", True): 3.0,
               ("psmnet", "psmnet", False): 4.0, ("psmnet", "psmnet", True): 20.0}

    def fake_interleaved(specs, rounds, runner):
        out = []
        for spec in specs:
            s = seconds[(spec.preset, spec.network, spec.plain)]
            out.append({"spec": dataclasses.asdict(spec), "label": spec.label(), "times_s": [s], "median_s": s,
                        "min_s": s, "max_s": s, "stages_s": {}, "peak_memory_mib": 10.0 * s})
        return out

    monkeypatch.setattr(bench, "run_interleaved", fake_interleaved)
    out = tmp_path / "bench.json"
    assert main(["benchmark", "--model", "fast-kitti", "--compare", "psmnet", "--compare-plain", "--no-baseline",
                 "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    labels = [r["label"] for r in report["results"]]
    assert labels == ["fast-kitti deeppruner opt-" + report["summary"]["precision"], "fast-kitti deeppruner plain",
                      "psmnet opt-" + report["summary"]["precision"], "psmnet plain"]
    fast = report["summary"]["per_network"]["fast-kitti"]
    assert fast["speedup_vs_plain"] == pytest.approx(3.0)
    assert fast["speedup_vs_psmnet"] == pytest.approx(4.0)
    assert fast["speedup_vs_psmnet_plain"] == pytest.approx(20.0)
    assert fast["memory_vs_psmnet"] == pytest.approx(0.25)
    assert report["summary"]["per_network"]["psmnet"]["speedup_vs_plain"] == pytest.approx(5.0)
