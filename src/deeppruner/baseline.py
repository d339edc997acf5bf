"""A full-range baseline: what DeepPruner's pruning saves, measured with the same building blocks.

:class:`FullRangeBaseline` is a PSMNet-style network built from DeepPruner's own layers: the
same SPP feature extractor, a concatenation cost volume over *every* integer disparity of the
cost-volume level (``max_disp / scale`` samples instead of PatchMatch's 14 and the pruned 9),
the cost aggregator's bottleneck and 3D hourglass over that volume, soft-argmax, and bilinear
upsampling to the input resolution.  It has no PatchMatch, confidence range or refinement.
Its weights are random: it exists to be timed side by side with the pruned model
(``deeppruner benchmark``), and runs through the same optimisations.
"""

from __future__ import annotations

import contextlib
from typing import Any

import torch
from torch import nn

from .aggregation import CostAggregator
from .config import DeepPrunerConfig
from .costvolume import sparse_cost_volume
from .features import FeatureExtractor
from .refinement import upsample_disparity


class FullRangeBaseline(nn.Module):
    """Full cost volume over all ``config.level_max_disp`` disparities, aggregated by a 3D hourglass.

    ``forward(left, right)`` takes ImageNet-normalised (B, 3, H, W) images and returns the
    (B, H, W) disparity in input pixels.  ``stage_timer`` and ``reference_kernels`` work as
    on :class:`~deeppruner.model.DeepPruner` (stages ``feature_extraction`` and
    ``cost_aggregation``).
    """

    def __init__(self, config: DeepPrunerConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or DeepPrunerConfig.preset("best-kitti")
        self.feature_extraction = FeatureExtractor(config)
        self.aggregation = CostAggregator(2 * config.feature_planes + 1, config.hourglass_planes)
        self.reference_kernels = False
        self.stage_timer: Any = None

    def _stage(self, name: str) -> Any:
        return self.stage_timer.stage(name) if self.stage_timer is not None else contextlib.nullcontext()

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Disparity (B, H, W) for a (B, 3, H, W) image pair (H, W multiples of the size multiple)."""
        cfg = self.config
        b = left.shape[0]
        with self._stage("feature_extraction"):
            matching = self.feature_extraction(torch.cat((left, right), dim=0))[0]
        with self._stage("cost_aggregation"):
            h, w = matching.shape[-2:]
            disparities = torch.arange(cfg.level_max_disp, device=left.device).view(1, -1, 1, 1)
            samples = disparities.expand(b, -1, h, w)
            volume = sparse_cost_volume(matching[:b], matching[b:], samples, reference=self.reference_kernels)
            disparity, _ = self.aggregation(volume, samples)
            del volume
            return upsample_disparity(disparity, cfg.scale).squeeze(1)
