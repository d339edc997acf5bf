"""The learned fusion network's ops: photometric error, shapes, bounds, initial blend."""

from __future__ import annotations

import math

import pytest
import torch

from deeppruner.network.fusion import FusionConfig, FusionNet, photometric_error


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


def test_fresh_net_blends_towards_the_first_candidate_with_no_correction() -> None:
    net = FusionNet(FusionConfig())
    left = torch.randint(0, 256, (2, 3, 32, 64)).float()
    right = torch.randint(0, 256, (2, 3, 32, 64)).float()
    cands = torch.stack([torch.full((2, 32, 64), v) for v in (10.0, 20.0, 40.0)], 1)
    out = net(left, right, cands, torch.ones_like(cands))
    w0 = math.exp(2) / (math.exp(2) + 2)
    expected = w0 * 10 + (1 - w0) / 2 * (20 + 40)
    assert out.shape == (2, 1, 32, 64)
    assert torch.allclose(out, torch.full_like(out, expected), atol=1e-4)


def test_output_stays_within_the_candidates_and_the_correction_bound() -> None:
    torch.manual_seed(1)
    config = FusionConfig(channels=8, dilations=(1, 2), max_correction=1.5)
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


def test_max_correction_zero_returns_the_blend_alone() -> None:
    torch.manual_seed(2)
    on = FusionNet(FusionConfig(channels=8, dilations=(1,)))
    for p in on.parameters():
        torch.nn.init.normal_(p, std=0.5)
    off = FusionNet(FusionConfig(channels=8, dilations=(1,), max_correction=0.0))
    off.load_state_dict(on.state_dict())  # the same weights load with the correction off
    img = torch.randint(0, 256, (1, 3, 16, 24)).float()
    cands = torch.stack([torch.full((1, 16, 24), v) for v in (7.0, 7.0, 7.0)], 1)
    out_off = off(img, img, cands, torch.ones_like(cands))
    assert torch.allclose(out_off, torch.full_like(out_off, 7.0), atol=1e-5)  # a blend of equal values
    assert not torch.allclose(on(img, img, cands, torch.ones_like(cands)), out_off)
    with pytest.raises(ValueError, match="max_correction >= 0"):
        FusionConfig(max_correction=-1.0)
