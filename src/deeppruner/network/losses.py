"""Training losses (paper section 3.4) and the official code's quantile variant.

Both are computed over pixels whose ground truth lies in ``0 < d < max_disp`` and take a
:class:`~deeppruner.network.model.DeepPrunerOutput`.  :func:`compute_loss` selects one by name.
"""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F

from .model import DeepPrunerOutput

LossFn = Callable[[DeepPrunerOutput, torch.Tensor, torch.Tensor], tuple[torch.Tensor, dict[str, torch.Tensor]]]


def smooth_l1(x: torch.Tensor) -> torch.Tensor:
    """Element-wise smooth-L1: 0.5 x^2 for |x| < 1, |x| - 0.5 otherwise."""
    return F.smooth_l1_loss(x, torch.zeros_like(x), reduction="none", beta=1.0)


def boomerang(x: torch.Tensor, weight_above: float, weight_below: float) -> torch.Tensor:
    """Unbalanced smooth-L1: ``weight_above`` where x > 0, ``weight_below`` elsewhere (element-wise)."""
    return torch.where(x > 0, weight_above, weight_below) * smooth_l1(x)


def lower_bound_loss(x: torch.Tensor, lam: float = 0.315) -> torch.Tensor:
    """Paper's l_lower(x), x = lower - gt: a bound above the truth costs (1 - lambda), below lambda."""
    return boomerang(x, 1.0 - lam, lam)


def upper_bound_loss(x: torch.Tensor, lam: float = 0.315) -> torch.Tensor:
    """Paper's l_upper(x), x = upper - gt: a bound above the truth costs lambda, below (1 - lambda)."""
    return boomerang(x, lam, 1.0 - lam)


def refined_maps(output: DeepPrunerOutput) -> list[torch.Tensor]:
    """The refinement maps a loss supervises besides the aggregation map.

    Fast has two refinement stages, both supervised (the final one and the first one); Best
    one.  A network without refinement (``use_refinement=False``) has none: its final map *is*
    the aggregation map (:class:`DeepPrunerOutput` gives one tensor for both), which must
    be counted once, not twice.
    """
    if output.disparity is output.ca_disparity:
        return []
    if output.refined_disparity is output.disparity:
        return [output.disparity]
    return [output.disparity, output.refined_disparity]


def zero_loss(output: DeepPrunerOutput) -> torch.Tensor:
    """A zero that reaches every parameter the loss would (for a batch without valid pixels).

    Backward through it gives every such parameter a zero gradient instead of none, so DDP
    processes (and the optimiser's state) agree whether or not a process saw valid pixels.
    """
    maps = (output.disparity, output.refined_disparity, output.ca_disparity,
            output.min_disparity, output.max_disparity)
    return sum(m.float().sum() for m in maps) * 0.0


def paper_loss(output: DeepPrunerOutput, target: torch.Tensor, mask: torch.Tensor, lam: float = 0.315,
               gamma: float = 2.4) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ls(y_cost - y) + ls(y_refine - y) + gamma (l_lower(l - y) + l_upper(u - y)), mean over ``mask``."""
    t = target[mask]
    terms = {"ca": smooth_l1(output.ca_disparity[mask] - t).mean()}
    for i, refined in enumerate(refined_maps(output)):
        terms[f"refined_{i}"] = smooth_l1(refined[mask] - t).mean()
    terms["lower"] = lower_bound_loss(output.min_disparity[mask] - t, lam).mean()
    terms["upper"] = upper_bound_loss(output.max_disparity[mask] - t, lam).mean()
    total = sum(v for k, v in terms.items() if k not in ("lower", "upper")) + gamma * (terms["lower"] + terms["upper"])
    return total, terms


def quantile_loss(output: DeepPrunerOutput, target: torch.Tensor, mask: torch.Tensor
                  ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The released training code's loss: 0.05 / 0.95 quantile losses on the bounds plus smooth-L1.

    Weights: 1.6 final refinement (Fast only), 1.3 refinement, 1.0 aggregation, 1.0 quantiles,
    0.7 smooth-L1 on both bounds.
    """
    t = target[mask]

    def pinball(pred: torch.Tensor, q: float) -> torch.Tensor:
        diff = t - pred[mask]
        return (diff * (q - (diff < 0).to(diff.dtype))).mean()

    def sl1(pred: torch.Tensor) -> torch.Tensor:
        return smooth_l1(pred[mask] - t).mean()

    terms = {"ca": sl1(output.ca_disparity),
             "quantile_lower": pinball(output.min_disparity, 0.05),
             "quantile_upper": pinball(output.max_disparity, 0.95),
             "lower": sl1(output.min_disparity), "upper": sl1(output.max_disparity)}
    total = (1.0 * terms["ca"] + 1.0 * (terms["quantile_lower"] + terms["quantile_upper"])
             + 0.7 * (terms["lower"] + terms["upper"]))
    if not refined_maps(output):  # no refinement: the aggregation map is counted once
        return total, terms
    terms["refined"] = sl1(output.refined_disparity)
    total = total + 1.3 * terms["refined"]
    if output.refined_disparity is not output.disparity:
        terms["refined_final"] = sl1(output.disparity)
        total = total + 1.6 * terms["refined_final"]
    return total, terms


LOSSES: dict[str, LossFn] = {"paper": paper_loss, "quantile": quantile_loss}


def compute_loss(name: str, output: DeepPrunerOutput, target: torch.Tensor, max_disp: float = 192.0
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Loss ``name`` ('paper' or 'quantile') over pixels with 0 < target < max_disp.

    ``target`` is (B, H, W) in input pixels.  Raises ``ValueError`` if no pixel is valid.
    """
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; choose one of {', '.join(LOSSES)}")
    mask = (target > 0) & (target < max_disp) & torch.isfinite(target)
    if not bool(mask.any()):
        raise ValueError("no ground-truth pixel with 0 < d < max_disp in this batch")
    return LOSSES[name](output, target, mask)
