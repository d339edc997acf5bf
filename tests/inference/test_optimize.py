"""The optimised code paths give the reference outputs.

* The efficient warping / correlation / cost-volume kernels equal the plain gather kernels
  exactly (same float operations, no reordering), on random data and on the fixtures.
* Batch-norm folding, oneDNN convolutions and channels-last change float rounding only: each
  network stage, fed the plain model's inputs on the golden fixtures, matches the plain stage
  (and the official tensors) to 1e-4 relative.  End to end, DeepPruner truncates disparities
  to whole pixels (columns, cost-volume samples), so a 1e-6 rounding change can move a sample
  by a pixel; the end-to-end check is therefore a bound on the disparity error (EPE), with the
  measured values in benchmarks/NOTES.md.
* The factored first convolution (sample-independent channels convolved once, in 2D) and
  the single-output-channel 3D convolution equal the dense convolutions to rounding.
* bfloat16 convolutions run and stay within a documented tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner.network.costvolume import FactoredVolume, factored_cost_volume, sparse_cost_volume
from deeppruner.network.features import ResidualBlock
from deeppruner.inference.optimize import (FactoredConv3d, FusedResidualBlock, InferenceConv,
                                           SingleOutputConv3d, fuse_batchnorm, optimize_for_inference)
from deeppruner.network.patchmatch import patch_match_1d
from deeppruner.network.warping import CorrelationVolume, correlation, warp_right
from conftest import CASES, HAS_BF16, load_golden, rel_err

STAGES = ("feature_extraction", "range_predictor", "aggregation", "refinement")


def flat(value: object) -> list[torch.Tensor]:
    """All tensors of a (nested) tuple/list output, in order."""
    if isinstance(value, torch.Tensor):
        return [value]
    return [t for v in value for t in flat(v)]  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def features() -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    return torch.randn(2, 8, 6, 40, generator=gen), torch.randn(2, 8, 6, 40, generator=gen)


def test_warp_right_matches_reference(features):
    _, right = features
    # Fractional, integer, negative and too-large disparities: clamping and the outside mask.
    disparity = torch.empty(2, 5, 6, 40).uniform_(-3.0, 45.0, generator=torch.Generator().manual_seed(1))
    disparity[:, 0] = disparity[:, 0].round()
    for zero_outside in (True, False):
        ref = warp_right(right, disparity, zero_outside, reference=True)
        assert torch.equal(warp_right(right, disparity, zero_outside), ref)


def test_correlation_and_volume_match_reference(features):
    left, right = features
    disparity = torch.empty(2, 7, 6, 40).uniform_(0.0, 12.0, generator=torch.Generator().manual_seed(2))
    ref = correlation(left, right, disparity, reference=True)
    torch.testing.assert_close(correlation(left, right, disparity), ref, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(CorrelationVolume(left, right, 12)(disparity), ref, rtol=1e-6, atol=1e-7)
    # Offsets beyond the volume fall back to the direct computation.
    torch.testing.assert_close(CorrelationVolume(left, right, 3)(disparity), ref, rtol=1e-6, atol=1e-7)
    # The matrix-product build sums in another order: equal to rounding, in either layout.
    for l, r in ((left, right), (left.contiguous(memory_format=torch.channels_last),
                                 right.contiguous(memory_format=torch.channels_last))):
        for offset in (12, 3):
            torch.testing.assert_close(CorrelationVolume(l, r, offset, method="matmul")(disparity), ref,
                                       rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError):
        CorrelationVolume(left, right, 12, method="fft")


@pytest.mark.parametrize("channels_last", [False, True])
def test_sparse_cost_volume_matches_reference(features, channels_last):
    left, right = features
    samples = torch.randint(-2, 45, (2, 4, 6, 40), generator=torch.Generator().manual_seed(3))
    extras = (torch.randn(2, 4, 6, 40), torch.randn(2, 4, 6, 40))
    ref = sparse_cost_volume(left, right, samples, *extras, reference=True)
    if channels_last:
        left = left.contiguous(memory_format=torch.channels_last)
    fast = sparse_cost_volume(left, right, samples, *extras)
    assert fast.is_contiguous(memory_format=torch.channels_last_3d) == channels_last
    assert torch.equal(fast, ref)


def test_patch_match_kernels_agree(features):
    left, right = features
    low = torch.zeros(2, 1, 6, 40)
    high = low + 10
    noise = torch.rand(2, 4, 6, 40, generator=torch.Generator().manual_seed(4))
    ref = patch_match_1d(left, right, low, high, 4, 2, noise=noise, reference=True)
    torch.testing.assert_close(patch_match_1d(left, right, low, high, 4, 2, noise=noise), ref,
                               rtol=1e-6, atol=1e-6)


def test_fused_conv_modules_match():
    torch.manual_seed(0)
    x = torch.randn(1, 4, 3, 16, 16)
    for conv, act in [(torch.nn.Conv3d(4, 8, 3, stride=(1, 2, 2), padding=1), torch.nn.LeakyReLU(0.1)),
                      (torch.nn.ConvTranspose3d(4, 8, 3, stride=(1, 2, 2), padding=1, output_padding=(0, 1, 1)),
                       None)]:
        ref = conv(x) if act is None else act(conv(x))
        for onednn in (True, False):
            out = InferenceConv(conv, act, channels_last=True, onednn=onednn)(x)
            torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("samples_count", [2, 5])
@pytest.mark.parametrize("channels_last", [False, True])
def test_factored_volume_and_conv_match_dense(features, channels_last, samples_count):
    left, right = features
    gen = torch.Generator().manual_seed(5)
    samples = torch.randint(-2, 45, (2, samples_count, 6, 40), generator=gen)
    extras = (torch.randn(2, 3, 6, 40, generator=gen),)
    if channels_last:
        left = left.contiguous(memory_format=torch.channels_last)
    dense = sparse_cost_volume(left, right, samples, *extras)
    factored = factored_cost_volume(left, right, samples, *extras)
    assert factored.shape == dense.shape and factored.dtype == dense.dtype
    assert torch.equal(factored.dense(), dense)
    c = left.shape[1]
    assert torch.equal(factored.varying(), dense[:, c:2 * c + 1])
    assert torch.equal(factored.constant(), torch.cat((dense[:, :c, 0], dense[:, 2 * c + 1:, 0]), dim=1))
    for stride, act in [(1, torch.nn.LeakyReLU(0.1)), (2, torch.nn.ReLU()), (1, None)]:
        conv = torch.nn.Conv3d(dense.shape[1], 6, 3, stride=(1, stride, stride), padding=1, bias=stride == 2)
        reference = conv(dense) if act is None else act(conv(dense))
        inference = InferenceConv(conv, act, channels_last=channels_last)
        factored_conv = FactoredConv3d(inference, left.shape[1], left.shape[1] + 1)
        torch.testing.assert_close(factored_conv(factored), reference, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(factored_conv(dense), reference, rtol=1e-4, atol=1e-5)


def test_fused_residual_add_matches_separate_add():
    gen = torch.Generator().manual_seed(7)
    x, other = torch.randn(2, 4, 9, 11, generator=gen), torch.randn(2, 6, 9, 11, generator=gen)
    conv = torch.nn.Conv2d(4, 6, 3, padding=1)
    for onednn in (True, False):
        for channels_last in (True, False):
            module = InferenceConv(conv, None, channels_last=channels_last, onednn=onednn)
            torch.testing.assert_close(module.add(x, other), conv(x) + other, rtol=1e-5, atol=1e-5)
    model = optimize_for_inference(torch.nn.Sequential(ResidualBlock(4, 4), ResidualBlock(4, 6, stride=2)).eval())
    assert all(isinstance(m, FusedResidualBlock) for m in model)


def test_single_output_conv_matches_conv3d():
    gen = torch.Generator().manual_seed(6)
    x = torch.randn(2, 5, 4, 7, 9, generator=gen)
    for kernel, bias, act in [(3, False, None), ((3, 1, 5), True, torch.nn.LeakyReLU(0.1)), (1, True, torch.nn.ReLU())]:
        conv = torch.nn.Conv3d(5, 1, kernel, padding=tuple(k // 2 for k in torch.nn.modules.utils._triple(kernel)),
                               bias=bias)
        reference = conv(x) if act is None else act(conv(x))
        for channels_last in (False, True):
            module = SingleOutputConv3d(InferenceConv(conv, act, channels_last=channels_last))
            torch.testing.assert_close(module(x), reference, rtol=1e-4, atol=1e-5)
    with pytest.raises(TypeError):
        SingleOutputConv3d(InferenceConv(torch.nn.Conv3d(5, 2, 3, padding=1)))


def _factored_inputs(records: dict[str, tuple], stage: str) -> FactoredVolume:
    """The FactoredVolume description of the dense volume a recorded stage was given."""
    matching = records["feature_extraction"][1][0]
    half = matching.shape[0] // 2
    args = records[stage][0]
    extras: tuple[torch.Tensor, ...] = ()
    if stage == "aggregation" and "range_predictor" in records:
        lower, upper = records["range_predictor"][1]
        extras = (lower[1], upper[1])
    return FactoredVolume(matching[:half], matching[half:], args[1].long(), extras)


@pytest.fixture(scope="module", params=CASES, ids=[c[1] for c in CASES])
def golden_run(request, golden_dir):
    """Plain model on a fixture, with each stage's inputs and outputs recorded."""
    name, preset = request.param
    data, model = load_golden(golden_dir, name, preset)
    records: dict[str, tuple] = {}
    hooks = [getattr(model, stage).register_forward_hook(
        lambda mod, args, out, stage=stage: records.__setitem__(stage, (args, out))) for stage in STAGES]
    with torch.inference_mode():
        out = model(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
    for h in hooks:
        h.remove()
    return data, model, records, out


def test_optimised_stages_match_plain_on_fixtures(golden_run):
    data, model, records, _ = golden_run
    # CI time: the Best fixture checks the full optimisation only, Fast checks each step.
    variants = ["onednn_channels_last"] if model.config.variant == "best" else \
        ["fused_bn", "onednn", "onednn_channels_last"]
    for variant in variants:
        if variant == "fused_bn":
            fast = fuse_batchnorm(model)
        else:
            fast = optimize_for_inference(model, channels_last=variant.endswith("channels_last"))
        with torch.inference_mode():
            for stage in STAGES:
                args, expected = records[stage]
                actual = getattr(fast, stage)(*args)
                for a, e in zip(flat(actual), flat(expected)):
                    assert rel_err(a, e) < 1e-4, (variant, stage)
                if stage in ("range_predictor", "aggregation") and variant != "fused_bn":
                    assert isinstance(getattr(fast, stage).stem[0][0][0], FactoredConv3d)
                    factored = _factored_inputs(records, stage)
                    assert torch.equal(factored.dense(), args[0])
                    for a, e in zip(flat(getattr(fast, stage)(factored, *args[1:])), flat(expected)):
                        assert rel_err(a, e) < 1e-4, (variant, stage, "factored")
            features = fast.feature_extraction(torch.cat((data["left"], data["right"])))
        for ours, ref in zip(features, data["features_left"]):
            assert rel_err(ours[:1], ref) < 1e-4, variant


# Measured (2-core Xeon, torch 2.13, oneDNN fp32) on the vendored fixtures (tests/fixtures):
# mean |optimised - official| 0.342 px for best-kitti and 6e-5 px for fast-sceneflow, 8.4 % / 0 %
# of pixels off by more than 1 px (on the earlier, larger official recordings: 0.037 / 0.294 px,
# 0.56 % / 6.4 %, so a few sample flips can move Fast as far).  The bounds leave room for
# another CPU's kernel choice (other rounding, other flips).
END_TO_END_BOUND = {"best": (0.6, 0.15), "fast": (0.5, 0.12)}  # (mean px, share > 1 px)


def test_optimised_end_to_end_on_fixtures(golden_run):
    """End to end only integer-sample flips separate the paths: bound their effect."""
    data, model, _, _ = golden_run
    fast = optimize_for_inference(model)
    with torch.inference_mode():
        out = fast(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
    outputs = data["outputs"]
    expected = outputs.get("refined_disparity_1", outputs["refined_disparity"])
    # The bounds come from the PatchMatch samples, which are truncated to whole pixels: on the
    # 256x320 Best fixture a few flips move them by 1.8 % (relative) at worst, 0.044 px on
    # average (Fast: 5e-6, 1e-4 px); the bounds below leave room for rounding only.
    bound_rel = {"best": 0.05, "fast": 1e-4}[model.config.variant]
    for key in ("min_disparity", "max_disparity"):
        ours, ref = getattr(out, key), outputs[key]
        assert rel_err(ours, ref) < bound_rel, key
        assert (ours - ref).abs().mean().item() < 0.1, key
    error = (out.disparity - expected).abs()
    mean_bound, share_bound = END_TO_END_BOUND[model.config.variant]
    assert error.mean().item() < mean_bound, error.mean().item()
    assert (error > 1).float().mean().item() < share_bound


def test_bfloat16_runs_within_tolerance(golden_dir):
    """|bf16 - fp32| within measured bounds; on CPUs without bfloat16, the clear error instead."""
    from deeppruner import DeepPrunerInputError
    from deeppruner.inference.precision import apply_precision

    # CI time: bfloat16 is checked on the Fast fixture only.
    data, model = load_golden(golden_dir, *CASES[1])
    if not HAS_BF16:
        with pytest.raises(DeepPrunerInputError, match="--precision bf16: this CPU has no bfloat16 support"):
            apply_precision(model, "bf16")
        return
    fast = optimize_for_inference(model, dtype=torch.bfloat16)
    fp32 = optimize_for_inference(model)
    with torch.inference_mode():
        features = fast.feature_extraction(torch.cat((data["left"], data["right"])))
        out = fast(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
        ref = fp32(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
    # bfloat16 keeps 8 mantissa bits; through ~50 layers features drift by a few per cent
    # (measured 0.030 relative).
    assert rel_err(features[0][:1], data["features_left"][0]) < 0.05
    # The fixture's images are noise, where matching is ambiguous and bf16 rounding moves
    # PatchMatch's choices: measured mean |bf16 - fp32| 18.5 px (lower bound 0.35 px) on the earlier
    # larger official recording; on the vendored fixture (tests/fixtures) the lower bound moves 2.30 px.
    assert (out.disparity - ref.disparity).abs().mean().item() < 25.0
    assert (out.min_disparity - ref.min_disparity).abs().mean().item() < 3.5
    # On a natural pair (the embedded demo, the default model and filter) the maps agree closely
    # except at a few pixels.  Since 2026-12-23 the default filter includes the learned fusion,
    # whose convolutions run in bfloat16 too since 2026-12-25: measured that day on an AVX512-BF16
    # EPYC, mean 0.101 px, 0.07 % of pixels over 3 px, max 17.5 px.  Before the fusion, with
    # --filter median: measured 2026-12-22 on an AVX512-BF16 EPYC, mean 0.216 px, 0.22 % of
    # pixels over 3 px (the pair embedded before: 0.233 px, 0.24 %).  No bound on the maximum: where
    # a rounding flips which network is picked or which surface a median window settles on, one
    # pixel jumps to a neighbour's value (max 35.7 px on 0.03 % of pixels; the networks alone,
    # unfiltered, max 7.6 px): the earlier 12 px maximum, written for Best alone, now applies to each
    # network unfiltered, below.
    from importlib import resources

    from deeppruner.inference.loading import load_predictor
    from deeppruner.io import read_image

    assets = resources.files("deeppruner") / "assets"
    left, right = (read_image(str(assets / f"demo_{side}.png")) for side in ("left", "right"))
    maps = [load_predictor(None, precision=p).predict(left, right)[0] for p in ("fp32", "bf16")]
    diff = abs(maps[1] - maps[0])
    assert 0 < diff.mean() < 0.5 and np.mean(diff > 3.0) < 0.01, (diff.mean(), np.mean(diff > 3.0))
    # The 12 px maximum still holds for each network's own map (measured max: Best 7.58, Fast 7.96 px).
    for preset in ("best-kitti", "fast-kitti"):
        maps = [load_predictor(preset, precision=p, filter="none").predict(left, right)[0]
                for p in ("fp32", "bf16")]
        assert abs(maps[1] - maps[0]).max() < 12.0, (preset, abs(maps[1] - maps[0]).max())


def test_bf16_on_a_cpu_without_it_is_a_clear_error(monkeypatch, tmp_path, capsys):
    """The branch CPUs without AVX512-BF16 take, tried here on any CPU."""
    from deeppruner import DeepPruner, DeepPrunerConfig, cli

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    from deeppruner.inference.precision import apply_precision

    with pytest.raises(ValueError, match="--precision bf16: this CPU has no bfloat16 support"):
        apply_precision(DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval(), "bf16")
    assert cli.main(["demo", "--precision", "bf16", "-o", str(tmp_path / "demo")]) == 2
    assert "--precision bf16: this CPU has no bfloat16 support" in capsys.readouterr().err


def test_apply_precision_modes():
    from deeppruner import DeepPruner, DeepPrunerConfig, DeepPrunerInputError
    from deeppruner.inference.precision import apply_precision

    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    assert apply_precision(model, "exact") is model
    fast = apply_precision(model, "fp32")
    assert fast is not model and fast.execution.factored_volumes and fast.execution.matmul_correlation \
        and fast.precision == "fp32"
    assert not model.execution.factored_volumes  # the original stays the exact model
    with pytest.raises(DeepPrunerInputError, match="--precision"):
        apply_precision(model, "fp16")
