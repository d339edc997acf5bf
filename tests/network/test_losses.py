"""The training losses' totals and masks by hand, on made-up outputs (no network needed).

Written for the surviving mutants of ``benchmarks/mutation.py`` (see benchmarks/NOTES.md):
the other loss tests checked term shapes and one term, not how the terms are combined.
"""

from __future__ import annotations

import pytest
import torch

from deeppruner.network.losses import compute_loss, paper_loss, quantile_loss, smooth_l1
from deeppruner.network.model import DeepPrunerOutput

T = torch.tensor([[[10.0, 20.0, 30.0, 0.0, 250.0, float("nan")]]])  # 3 valid pixels


def _output(fast: bool) -> DeepPrunerOutput:
    d = T.nan_to_num(0.0)
    final = d + torch.tensor([0.5, -2.0, 3.0, 1.0, 1.0, 1.0])
    refined = d + torch.tensor([1.0, 0.0, -0.2, 1.0, 1.0, 1.0]) if fast else final
    return DeepPrunerOutput(
        disparity=final, refined_disparity=refined,
        ca_disparity=d + torch.tensor([-1.5, 0.3, 0.0, 1.0, 1.0, 1.0]),
        min_disparity=d + torch.tensor([-4.0, 0.5, -0.1, 1.0, 1.0, 1.0]),
        max_disparity=d + torch.tensor([2.0, -3.0, 6.0, 1.0, 1.0, 1.0]))


def _sl1(values: list[float]) -> float:
    return sum(0.5 * v * v if abs(v) < 1 else abs(v) - 0.5 for v in values) / len(values)


def _boomerang(values: list[float], above: float, below: float) -> float:
    return sum((above if v > 0 else below) * (0.5 * v * v if abs(v) < 1 else abs(v) - 0.5)
               for v in values) / len(values)


@pytest.mark.parametrize("fast", [False, True])
def test_paper_loss_total_by_hand(fast):
    lam, gamma = 0.315, 2.4
    total, terms = compute_loss("paper", _output(fast), T, max_disp=192.0)
    ca, final, refined = _sl1([-1.5, 0.3, 0.0]), _sl1([0.5, -2.0, 3.0]), _sl1([1.0, 0.0, -0.2])
    lower = _boomerang([-4.0, 0.5, -0.1], 1 - lam, lam)   # above the truth costs 1 - lambda
    upper = _boomerang([2.0, -3.0, 6.0], lam, 1 - lam)    # above the truth costs lambda
    assert terms["ca"].item() == pytest.approx(ca) and terms["refined_0"].item() == pytest.approx(final)
    assert terms["lower"].item() == pytest.approx(lower) and terms["upper"].item() == pytest.approx(upper)
    expected = ca + final + (refined if fast else 0.0) + gamma * (lower + upper)
    assert total.item() == pytest.approx(expected, rel=1e-6)
    assert ("refined_1" in terms) == fast


@pytest.mark.parametrize("fast", [False, True])
def test_quantile_loss_total_by_hand(fast):
    def pinball(errors: list[float], q: float) -> float:  # errors = truth - prediction
        return sum(e * (q - (1.0 if e < 0 else 0.0)) for e in errors) / len(errors)

    total, terms = compute_loss("quantile", _output(fast), T)
    refined = [1.0, 0.0, -0.2] if fast else [0.5, -2.0, 3.0]
    expected = (1.3 * _sl1(refined) + 1.0 * _sl1([-1.5, 0.3, 0.0])
                + pinball([4.0, -0.5, 0.1], 0.05) + pinball([-2.0, 3.0, -6.0], 0.95)
                + 0.7 * (_sl1([-4.0, 0.5, -0.1]) + _sl1([2.0, -3.0, 6.0])))
    if fast:
        expected += 1.6 * _sl1([0.5, -2.0, 3.0])
    assert total.item() == pytest.approx(expected, rel=1e-6)
    assert terms["quantile_lower"].item() == pytest.approx(pinball([4.0, -0.5, 0.1], 0.05))
    assert ("refined_final" in terms) == fast


def test_mask_is_open_interval_and_finite():
    out = _output(False)
    # A target equal to max_disp, and one at exactly 0, are not supervised.
    edge = torch.tensor([[[10.0, 20.0, 30.0, 0.0, 192.0, float("inf")]]])
    full, _ = compute_loss("paper", out, edge, max_disp=192.0)
    three, _ = compute_loss("paper", out, T, max_disp=192.0)
    assert full.item() == pytest.approx(three.item())
    mask = torch.tensor([[[True, True, True, False, False, False]]])
    direct, _ = paper_loss(out, edge, mask)
    assert direct.item() == pytest.approx(three.item())
    with pytest.raises(ValueError, match="no ground-truth pixel"):
        compute_loss("paper", out, torch.full((1, 1, 6), 192.0), max_disp=192.0)
    assert quantile_loss(out, T, mask)[0].item() == pytest.approx(compute_loss("quantile", out, T)[0].item())


def test_smooth_l1_switches_at_one():
    x = torch.tensor([-1.0, 0.999, 1.0, 1.001])
    assert smooth_l1(x).tolist() == pytest.approx([0.5, 0.5 * 0.999 ** 2, 0.5, 0.501])


def test_defaults_are_the_papers():
    """lambda = 0.315 and max_disp = 192 when not given; sub-pixel targets are supervised."""
    from deeppruner.network.losses import lower_bound_loss, upper_bound_loss

    x = torch.tensor([-2.0, 0.5, 3.0])
    assert torch.equal(lower_bound_loss(x), lower_bound_loss(x, 0.315))
    assert torch.equal(upper_bound_loss(x), upper_bound_loss(x, 0.315))
    out = _output(False)
    edges = torch.tensor([[[10.0, 20.0, 30.0, 0.0, 192.0, 0.0]]])
    assert compute_loss("paper", out, edges)[0].item() == pytest.approx(compute_loss("paper", out, T)[0].item())
    small = torch.tensor([[[10.0, 20.0, 30.0, 0.5, 191.5, 0.0]]])  # 0.5 and 191.5 px count
    total, terms = compute_loss("paper", out, small)
    mask = torch.tensor([[[True, True, True, True, True, False]]])
    assert total.item() == pytest.approx(paper_loss(out, small, mask)[0].item())
    assert total.item() != pytest.approx(compute_loss("paper", out, T)[0].item())
