"""The differentiable PatchMatch layers: propagation, evaluation, sampling, the 1-D search."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from deeppruner.network.patchmatch import (grouped_soft_argmax, interval_particles, one_hot_filters,
                                           patch_match_1d, propagate)
from deeppruner.network.warping import correlation, right_columns, warp_right


@pytest.mark.parametrize("axis", ["horizontal", "vertical"])
@pytest.mark.parametrize("filter_size", [3, 5])
def test_propagate_equals_one_hot_convolution(axis, filter_size):
    field = torch.rand(2, 4, 7, 9)
    r = filter_size // 2
    pad = (0, r, 0) if axis == "vertical" else (0, 0, r)
    conv = F.conv3d(field.unsqueeze(1), one_hot_filters(filter_size, axis), padding=pad)  # (B, fs, K, H, W)
    expected = conv.permute(0, 2, 1, 3, 4).reshape(2, 4 * filter_size, 7, 9)
    assert torch.equal(propagate(field, filter_size, axis), expected)


def test_propagate_moves_neighbours():
    field = torch.arange(12.0).view(1, 1, 3, 4)
    out = propagate(field, 3, "horizontal").view(1, 1, 3, 3, 4)
    # Candidate 0 is the left neighbour, 1 the pixel itself, 2 the right neighbour; zeros beyond.
    assert out[0, 0, :, 1, 2].tolist() == [field[0, 0, 1, 1].item(), field[0, 0, 1, 2].item(), field[0, 0, 1, 3].item()]
    assert out[0, 0, 0, 1, 0].item() == 0.0 and out[0, 0, 2, 1, 3].item() == 0.0
    vert = propagate(field, 3, "vertical").view(1, 1, 3, 3, 4)
    assert vert[0, 0, :, 1, 2].tolist() == [2.0, 6.0, 10.0]
    with pytest.raises(ValueError):
        propagate(field, 3, "diagonal")


def test_grouped_soft_argmax():
    scores = torch.tensor([0.0, 0.0, 100.0, 1.0, 1.0, 1.0]).view(1, 6, 1, 1)
    values = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).view(1, 6, 1, 1)
    (out,) = grouped_soft_argmax(scores, 3, values)
    assert out.shape == (1, 2, 1, 1)
    assert out[0, 0].item() == pytest.approx(3.0)  # dominated by the large score
    assert out[0, 1].item() == pytest.approx(5.0)  # equal scores: plain mean


def test_interval_particles_cover_their_intervals():
    low = torch.zeros(1, 1, 2, 2)
    high = torch.full((1, 1, 2, 2), 48.0)
    offsets, starts = interval_particles(low, high, 12)
    assert offsets.shape == starts.shape == (1, 12, 2, 2)
    assert (offsets >= 0).all() and (offsets < 1).all()
    assert starts[0, :, 0, 0].tolist() == pytest.approx([4.0 * i for i in range(12)])
    with pytest.raises(ValueError, match="shape"):
        interval_particles(low, high, 12, noise=torch.rand(1, 11, 2, 2))


def test_right_columns_clamp_and_truncate():
    d = torch.tensor([0.0, 0.5, 1.9, 5.0, -2.0]).view(1, 5, 1, 1).expand(1, 5, 1, 3)
    index, inside = right_columns(d, 3)
    # x = 2: 2 - 0 = 2, 2 - 0.5 = 1.5 -> 1, 2 - 1.9 = 0.1 -> 0, 2 - 5 < 0 -> 0, 2 + 2 = 4 -> 2
    assert index[0, :, 0, 2].tolist() == [2, 1, 0, 0, 2]
    assert inside[0, :, 0, 2].tolist() == [True, True, True, False, False]


def test_warp_and_correlation_semantics():
    torch.manual_seed(0)
    left, right = torch.randn(1, 4, 3, 8), torch.randn(1, 4, 3, 8)
    d = torch.full((1, 2, 3, 8), 2.0)
    d[:, 1] = 3.7
    warped = warp_right(right, d, reference=True)
    assert torch.equal(warped[:, :, 0, :, 2:], right[:, :, :, :6])
    assert (warped[:, :, 0, :, :2] == 0).all()  # outside the right image: zero
    assert torch.equal(warped, warp_right(right, d))  # optimised path, same values
    corr = correlation(left, right, d, reference=True)
    clamped = right[..., 0:1].expand(-1, -1, -1, 2)
    assert torch.allclose(corr[:, 0, :, :2], (left[..., :2] * clamped).mean(1))  # clamped, not zeroed
    assert torch.allclose(correlation(left, right, d), corr)


def test_patch_match_1d_finds_a_constant_shift():
    torch.manual_seed(0)
    true_d = 7
    right = torch.randn(1, 16, 24, 64)
    left = torch.zeros_like(right)
    left[..., true_d:] = right[..., :-true_d]
    low, high = torch.zeros(1, 1, 24, 64), torch.full((1, 1, 24, 64), 24.0)
    particles = patch_match_1d(left, right, low, high, sample_count=4, iteration_count=3, temperature=50.0)
    assert particles.shape == (1, 4, 24, 64)
    # The interval holding the truth ([6, 12)) converges onto it.  Columns are truncated, so
    # x - d reads column x - 7 for every d in (6, 7].
    assert (torch.ceil(particles[0, 1, :, 16:]) == true_d).float().mean() > 0.95
    # Every particle stays inside its interval.
    for k in range(4):
        assert (particles[0, k] >= 6 * k - 1e-4).all() and (particles[0, k] <= 6 * (k + 1) + 1e-4).all()


def test_patch_match_1d_is_differentiable():
    torch.manual_seed(0)
    left = torch.randn(1, 8, 16, 32, requires_grad=True)
    right = torch.randn(1, 8, 16, 32, requires_grad=True)
    low, high = torch.zeros(1, 1, 16, 32), torch.full((1, 1, 16, 32), 12.0)
    particles = patch_match_1d(left, right, low, high, 3, 2)
    particles.sum().backward()
    assert left.grad is not None and left.grad.abs().sum() > 0
    assert right.grad is not None and right.grad.abs().sum() > 0


def test_reference_and_default_kernels_agree():
    torch.manual_seed(1)
    left, right = torch.randn(1, 8, 16, 32), torch.randn(1, 8, 16, 32)
    low, high = torch.zeros(1, 1, 16, 32), torch.full((1, 1, 16, 32), 12.0)
    noise = torch.rand(1, 6, 16, 32)
    a = patch_match_1d(left, right, low, high, 6, 2, noise=noise)
    b = patch_match_1d(left, right, low, high, 6, 2, noise=noise, reference=True)
    assert torch.allclose(a, b, atol=1e-5)
