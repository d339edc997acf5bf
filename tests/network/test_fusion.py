"""The learned fusion network's ops: photometric error, patch correlation, shapes, bounds, initial blend."""

from __future__ import annotations

import math

import pytest
import torch

from deeppruner.network.fusion import FusionConfig, FusionNet, photometric_error, windowed_ncc


def test_photometric_error_is_zero_at_the_true_disparity_and_one_without_a_match() -> None:
    g = torch.Generator().manual_seed(0)
    scene = torch.rand(1, 3, 16, 48, generator=g)
    shift = 5
    left, right = scene[..., :-shift], scene[..., shift:]  # left(x) = right(x - 5): disparity 5
    assert torch.equal(left[..., shift:], right[..., :-shift])
    d = torch.full((1, 1, 16, 48 - shift), float(shift))
    err = photometric_error(left, right, d)
    assert err.shape == (1, 1, 16, 48 - shift)
    assert err[..., shift:].abs().max() < 1e-5
    assert torch.all(err[..., :shift] == 1.0)  # x - d < 0: no match in the right view
    wrong = photometric_error(left, right, d + 2.0)
    assert wrong[..., shift + 2:].mean() > 0.1  # a wrong disparity is seen


def test_windowed_ncc_ignores_gain_and_offset_and_sees_a_wrong_disparity() -> None:
    g = torch.Generator().manual_seed(0)
    scene = torch.rand(1, 3, 20, 60, generator=g)
    shift, k = 6, 5
    left = scene[..., :-shift]
    right = 0.5 * scene[..., shift:] + 0.2  # another exposure: gain and offset
    d = torch.full((1, 1, 20, 60 - shift), float(shift))
    score, contrast = windowed_ncc(left, right, d, k)
    assert score.shape == contrast.shape == (1, 1, 20, 60 - shift)
    inner = score[..., shift + k // 2:]  # windows whose neighbours all have a match
    assert inner.min() > 0.9  # 1 up to the variance floor
    assert torch.all(score[..., :shift] == -1.0)  # x - d < 0: no match in the right view
    wrong, _ = windowed_ncc(left, right, d + 3.0, k)
    assert wrong[..., shift + 3 + k // 2:].mean() < 0.3
    assert contrast[..., k:-k].min() > 0.05  # a random texture has contrast


def test_windowed_ncc_is_near_zero_on_flat_patches() -> None:
    flat = torch.full((1, 3, 12, 30), 0.4)
    noisy = flat + 0.001 * torch.randn(1, 3, 12, 30, generator=torch.Generator().manual_seed(1))
    score, contrast = windowed_ncc(flat, noisy, torch.zeros(1, 1, 12, 30), 5)
    assert score.abs().max() < 0.1  # correlating noise with a flat patch says nothing
    assert contrast.max() < 1e-3


@pytest.mark.parametrize(("scale", "size"), [(1, (32, 64)), (2, (32, 64)), (2, (33, 65)), (4, (30, 70))])
def test_fresh_net_blends_towards_the_first_candidate_with_no_correction(scale: int, size: tuple[int, int]) -> None:
    net = FusionNet(FusionConfig(scale=scale))
    h, w = size  # sizes that the block resolution does not divide are pooled with the edge cells partial
    left = torch.randint(0, 256, (2, 3, h, w)).float()
    right = torch.randint(0, 256, (2, 3, h, w)).float()
    cands = torch.stack([torch.full((2, h, w), v) for v in (10.0, 20.0, 40.0)], 1)
    out = net(left, right, cands, torch.ones_like(cands))
    w0 = math.exp(2) / (math.exp(2) + 2)
    expected = w0 * 10 + (1 - w0) / 2 * (20 + 40)
    assert out.shape == (2, 1, h, w)
    assert torch.allclose(out, torch.full_like(out, expected), atol=1e-4)


@pytest.mark.parametrize("scale", [1, 2])
def test_output_stays_within_the_candidates_and_the_correction_bound(scale: int) -> None:
    torch.manual_seed(1)
    config = FusionConfig(channels=8, dilations=(1, 2), max_correction=1.5, scale=scale)
    net = FusionNet(config)
    for p in net.parameters():  # a trained-looking, arbitrary head
        torch.nn.init.normal_(p, std=0.5)
    left = torch.randint(0, 256, (1, 3, 24, 40)).float()
    right = torch.randint(0, 256, (1, 3, 24, 40)).float()
    cands = torch.rand(1, 3, 24, 40) * 30
    out = net(left, right, cands, torch.rand_like(cands) * 5)
    assert torch.all(out >= cands.amin(1, keepdim=True) - 1.5 - 1e-4)
    assert torch.all(out <= cands.amax(1, keepdim=True) + 1.5 + 1e-4)
    out.mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


def test_wrong_number_of_candidates_and_bad_configs_are_refused() -> None:
    net = FusionNet(FusionConfig(channels=4, dilations=(1,)))
    img = torch.zeros(1, 3, 8, 8)
    with pytest.raises(ValueError, match="3 candidate maps"):
        net(img, img, torch.zeros(1, 2, 8, 8), torch.zeros(1, 2, 8, 8))
    with pytest.raises(ValueError, match="FusionConfig"):
        FusionConfig(dilations=(0,))
    with pytest.raises(ValueError, match="scale must be >= 1"):
        FusionConfig(scale=0)
    for window in (1, 4, -3):
        with pytest.raises(ValueError, match="ncc_window must be 0 or an odd size"):
            FusionConfig(ncc_window=window)


def test_patch_correlation_inputs_widen_the_stem_and_keep_the_initial_blend() -> None:
    plain, ncc = FusionNet(FusionConfig(candidates=4)), FusionNet(FusionConfig(candidates=4, ncc_window=5))
    assert ncc.stem.in_channels == plain.stem.in_channels + 5  # a correlation per candidate, the contrast
    left = torch.randint(0, 256, (1, 3, 32, 64)).float()
    cands = torch.stack([torch.full((1, 32, 64), v) for v in (10.0, 20.0, 40.0, 5.0)], 1)
    out = ncc(left, left, cands, torch.ones_like(cands))
    w0 = math.exp(2) / (math.exp(2) + 3)
    assert torch.allclose(out, torch.full_like(out, w0 * 10 + (1 - w0) / 3 * 65), atol=1e-4)


@pytest.mark.parametrize(("scale", "reaches"), [(1, False), (2, True)])
def test_pooled_blocks_widen_the_context(scale: int, reaches: bool) -> None:
    """Blocks with dilations (1, 2, 4) see about 12 px at full resolution and twice that pooled:
    a pixel 15 px away moves the output only at scale 2."""
    torch.manual_seed(3)
    net = FusionNet(FusionConfig(channels=8, dilations=(1, 2, 4), scale=scale))
    torch.nn.init.normal_(net.head.weight, std=0.1)  # a fresh head is zero: nothing would flow back
    left = torch.randint(0, 256, (1, 3, 32, 64)).float()
    cands = (torch.rand(1, 3, 32, 64) * 20).requires_grad_()
    net(left, left, cands, torch.ones_like(cands))[0, 0, 16, 48].backward()
    grad = cands.grad[0].abs().sum(0)
    assert grad[16, 48] > 0
    assert (grad[16, 33] > 0) == reaches


def test_the_true_disparity_is_a_peak_of_the_patch_correlation() -> None:
    """On a texture, one pixel either side of the true disparity scores lower (what a fusion input
    of the correlation's change either side of a candidate would read; tried 2026-12-25, not kept)."""
    g = torch.Generator().manual_seed(2)
    scene = torch.nn.functional.avg_pool2d(torch.rand(1, 3, 24, 80, generator=g), 3, 1, 1)  # some correlation length
    shift, k = 8, 5
    left, right = scene[..., :-shift], scene[..., shift:]
    d = torch.full((1, 1, 24, 80 - shift), float(shift))
    at, _ = windowed_ncc(left, right, d, k)
    sides, _ = windowed_ncc(left, right, torch.cat([d - 1.0, d + 1.0], 1), k)
    inner = (..., slice(k, -k), slice(shift + 1 + k, -k))
    assert torch.all(sides[:, 0][inner] < at[:, 0][inner]) and torch.all(sides[:, 1][inner] < at[:, 0][inner])
    off, _ = windowed_ncc(left, right, d + 1.0, k)  # a candidate one pixel off sits on a slope
    off_sides, _ = windowed_ncc(left, right, torch.cat([d, d + 2.0], 1), k)
    assert (off_sides[:, 0][inner] > off[:, 0][inner]).float().mean() > 0.95
