"""``--precision auto``: bf16 where the CPU computes it natively, and how far bf16 is from fp32.

The bounds are measured on the trained default model (the embedded weights) and fast-kitti;
on a CPU without native bfloat16 the tests check that ``auto`` means ``fp32`` instead.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import deeppruner
from deeppruner.data import SyntheticStereo
from deeppruner.evaluation.metrics import d1, epe
from deeppruner.inference import DEFAULT_PRECISION, resolve_precision
from deeppruner.inference import precision as precision_module
from deeppruner.inference.demo import demo_asset_paths
from deeppruner.inference.pairs import read_pair
from deeppruner.inference.precision import apply_precision, cpu_has_native_bf16
from deeppruner.inference.predictor import TorchPredictor

# Measured 2026-12-15 on a Xeon with AMX (5 held-out synthetic pairs: 256x512, seed 0,
# version 1).  Earlier fast-kitti file (600 steps from random): demo pair mean |bf16 - fp32|
# 0.2298 px; EPE fp32 12.3110 / bf16 12.3042 px, D1 69.886 / 69.868 %.  fast-kitti file of
# step 1200 (features from Best): stored float32, demo 0.2915 px, EPE 6.6538 / 6.6587 px, D1
# 37.523 / 37.868 % (delta 0.34 points); as shipped (float16 storage) demo 0.2805 px, EPE
# 6.6571 / 6.6472 px (delta 0.0099), D1 37.556 / 37.616 %.  best-kitti (the default): the
# phase-3 step-1350 file gave demo 0.3289 px, EPE delta 0.039 px, D1 delta 0.27 points (the
# step-625 file 0.019 px / 0.66 points); the phase-5 step-400 file demo 0.3011 px, EPE 5.2786 /
# 5.2808 px, D1 34.872 / 34.723 %.  Trained models' integer samples sit closer to their
# rounding edges than the first Fast file's did.  Bounds are about 1.5-3x the largest measured
# differences, per preset.  Re-measured 2026-12-21 on an AMD EPYC with AVX512-BF16 (no AMX) with
# the files embedded then (Best sha256 bc9aa112..., Fast f87382b6...): Best demo 0.3172 px, EPE
# 3.5531 / 3.5489 px, D1 21.387 / 21.365 %; Fast demo 0.2246 px, EPE 2.7757 / 2.7721 px, D1
# 11.764 / 11.679 % (all inside the bounds).
DEMO_MEAN_DIFF_BOUND_PX = 0.5
EPE_DELTA_BOUND_PX = {"fast-kitti": 0.03, "best-kitti": 0.06}
D1_DELTA_BOUND_POINTS = {"fast-kitti": 1.0, "best-kitti": 2.0}  # d1() is in percent

NATIVE = cpu_has_native_bf16()


def test_default_precision_is_auto_resolved():
    assert DEFAULT_PRECISION in ("bf16", "fp32")
    assert DEFAULT_PRECISION == resolve_precision("auto") == ("bf16" if NATIVE else "fp32")
    assert resolve_precision("exact") == "exact" and resolve_precision("bf16", "cuda") == "bf16"
    assert resolve_precision("auto", "cuda") == "fp32"  # CUDA: fp32 unless told


def test_auto_is_fp32_without_native_bf16(monkeypatch):
    monkeypatch.setattr(precision_module, "cpu_flags", lambda path="/proc/cpuinfo": {"avx512f", "avx2"})
    precision_module.cpu_has_native_bf16.cache_clear()
    try:
        assert precision_module.resolve_precision("auto") == "fp32"
    finally:
        precision_module.cpu_has_native_bf16.cache_clear()


def test_cpu_flags_parses_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16 amx_bf16\n")
    assert {"avx512_bf16", "amx_bf16"} <= precision_module.cpu_flags(str(info))
    assert precision_module.cpu_flags(str(tmp_path / "missing")) == set()


def _presets() -> list[str]:
    names = [deeppruner.network.model.DEFAULT_PRESET, "fast-kitti"]
    return list(dict.fromkeys(names))


@pytest.fixture(scope="module", params=_presets())
def models(request):
    model = deeppruner.load_model() if request.param == deeppruner.network.model.DEFAULT_PRESET \
        else deeppruner.load_model(request.param)
    if model.weights_source == "random initialisation":
        pytest.skip(f"{request.param}: no trained weights ship with the package")
    auto = apply_precision(model, "auto")
    assert auto.precision == DEFAULT_PRECISION
    if not NATIVE:
        return None
    return TorchPredictor(apply_precision(model, "fp32")), TorchPredictor(auto), request.param


def test_auto_on_demo_pair_is_close_to_fp32(models):
    if models is None:
        assert DEFAULT_PRECISION == "fp32"
        return
    fp32, bf16, _ = models
    assert bf16.precision == "bf16"
    paths = demo_asset_paths()
    left, right = read_pair(paths["left"], paths["right"])
    a, _ = fp32.predict(left, right)
    b, _ = bf16.predict(left, right)
    diff = float(np.abs(a - b).mean())
    print(f"demo mean |bf16 - fp32| {diff:.4f} px")
    assert diff <= DEMO_MEAN_DIFF_BOUND_PX, diff


def _held_out_means(*predictors) -> list[np.ndarray]:
    """(mean EPE, mean D1) of each predictor on the first 5 held-out synthetic pairs."""
    data = SyntheticStereo(5, (256, 512), seed=0, version=1)
    scores: list[list[tuple[float, float]]] = [[] for _ in predictors]
    for i in range(len(data)):
        sample = data[i]
        for predictor, out in zip(predictors, scores):
            disparity, _ = predictor.predict(sample.left, sample.right)
            out.append((epe(disparity, sample.disparity, sample.valid), d1(disparity, sample.disparity, sample.valid)))
    return [np.mean(out, axis=0) for out in scores]


def test_auto_on_held_out_synthetic_keeps_accuracy(models):
    if models is None:
        assert DEFAULT_PRECISION == "fp32"
        return
    fp32, bf16, preset = models
    (e32, d32), (e16, d16) = _held_out_means(fp32, bf16)
    print(f"EPE fp32 {e32:.4f} bf16 {e16:.4f}; D1 fp32 {d32:.4f} bf16 {d16:.4f}")
    assert abs(e16 - e32) <= EPE_DELTA_BOUND_PX[preset]
    assert abs(d16 - d32) <= D1_DELTA_BOUND_POINTS[preset]


def test_bf16_unsupported_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False, raising=False)
    with pytest.raises(deeppruner.DeepPrunerInputError, match="no bfloat16"):
        apply_precision(deeppruner.DeepPruner(deeppruner.DeepPrunerConfig.preset("fast-kitti")), "bf16")


# The whole default (both networks, the median filter, SGM and the fusion, --vertical-align auto):
# measured 2026-12-24 on an AMD EPYC with AVX512-BF16, 5 held-out pairs (256x512, seed 0,
# version 1): EPE fp32 1.8509 / bf16 1.8374 px, D1 6.1058 / 6.0793 %; demo mean |bf16 - fp32| 0.1431 px.
# On all 20 held-out pairs (deeppruner evaluate, exact against bf16): v1 EPE 1.1815 / 1.1784 px,
# D1 4.393 / 4.417 %; v2 3.5648 / 3.5779 px, 27.346 / 27.359 %.  Bounds 3.7x (EPE) and
# 11x (D1, noisier over 5 pairs) the 5-pair differences.
DEFAULT_EPE_DELTA_BOUND_PX = 0.05
DEFAULT_D1_DELTA_BOUND_POINTS = 0.3


def test_the_whole_default_in_bf16_keeps_its_accuracy():
    from deeppruner.inference.loading import load_predictor

    if not NATIVE:
        assert load_predictor(precision="auto", filter="none", align="off").precision == "fp32"
        return
    fp32, bf16 = load_predictor(precision="fp32"), load_predictor(precision="auto")
    assert bf16.precision == "bf16" and bf16.filter_name == "fusion+planes"
    paths = demo_asset_paths()
    left, right = read_pair(paths["left"], paths["right"])
    demo = float(np.abs(fp32.predict(left, right)[0] - bf16.predict(left, right)[0]).mean())
    (e32, d32), (e16, d16) = _held_out_means(fp32, bf16)
    print(f"demo {demo:.4f} px; EPE fp32 {e32:.4f} bf16 {e16:.4f}; D1 fp32 {d32:.4f} bf16 {d16:.4f}")
    assert demo <= DEMO_MEAN_DIFF_BOUND_PX, demo
    assert abs(e16 - e32) <= DEFAULT_EPE_DELTA_BOUND_PX
    assert abs(d16 - d32) <= DEFAULT_D1_DELTA_BOUND_POINTS
