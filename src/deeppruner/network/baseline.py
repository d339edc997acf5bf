"""A full-range baseline: what DeepPruner's pruning saves, measured on the same features.

:class:`FullRangeBaseline` is PSMNet-style (Chang & Chen, CVPR 2018, the network the paper
compares against): DeepPruner's own SPP feature extractor, a concatenation cost volume over
*every* integer disparity of the cost-volume level (``max_disp / scale`` samples instead of
PatchMatch's 14 and the pruned 9), PSMNet's stacked-hourglass 3D aggregation (a 32-plane
stem and three hourglasses with intermediate scores, strided in disparity too), trilinear
upsampling of the scores to every full-resolution disparity and soft-argmax.  There is no
PatchMatch, confidence range or refinement.  Its weights are random: it exists to be timed
side by side with the pruned model (``deeppruner benchmark``), through the same optimisations.

``aggregation="light"`` swaps in DeepPruner's single 16-plane cost aggregator instead (a far
lighter full-range network than PSMNet, for a second point of comparison).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .aggregation import CostAggregator
from .config import DeepPrunerConfig
from .costvolume import cost_volume
from .execution import Executable
from .features import FeatureExtractor
from .layers import init_weights, soft_argmax
from .psmnet import StackedHourglass, conv_bn_3d, score_head
from .refinement import upsample_disparity


class StackedHourglassAggregation(nn.Module):
    """PSMNet's 3D aggregation: stem, three stacked hourglasses, summed per-stage scores.

    Maps a (B, C, D, h, w) volume to (B, D, h, w) matching scores (inference path: the three
    score heads are summed, as PSMNet does at test time).  The blocks are
    :mod:`deeppruner.network.psmnet`'s; only the running sum of the heads' scores is kept
    (:class:`~deeppruner.network.psmnet.PSMNet` keeps each head's, which its training needs).
    """

    def __init__(self, volume_planes: int, planes: int = 32) -> None:
        super().__init__()
        self.stem = nn.Sequential(conv_bn_3d(volume_planes, planes), conv_bn_3d(planes, planes))
        self.stem_res = nn.Sequential(conv_bn_3d(planes, planes), conv_bn_3d(planes, planes, relu=False))
        self.hourglasses = nn.ModuleList([StackedHourglass(planes) for _ in range(3)])
        self.heads = nn.ModuleList([score_head(planes) for _ in range(3)])
        init_weights(self)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """Scores (B, D, h, w) for a (B, C, D, h, w) volume (D, h, w divisible by 4)."""
        cost0 = self.stem(volume)
        cost0 = self.stem_res(cost0) + cost0
        x, first_pre, post = cost0, None, None
        scores = None
        for index, (hourglass, head) in enumerate(zip(self.hourglasses, self.heads)):
            out, pre, post = hourglass(x, first_pre, post)
            first_pre = pre if index == 0 else first_pre
            x = out + cost0
            scores = head(x) if scores is None else scores + head(x)
        return scores.squeeze(1)


class FullRangeBaseline(Executable, nn.Module):
    """Full cost volume over all ``config.level_max_disp`` disparities, PSMNet-style aggregation.

    ``forward(left, right)`` takes ImageNet-normalised (B, 3, H, W) images and returns the
    (B, H, W) disparity in input pixels.  ``execution`` (its ``reference_kernels`` and
    ``factored_volumes``) and stage hooks work as on :class:`~deeppruner.network.model.DeepPruner`
    (stages ``feature_extraction`` and ``cost_aggregation``).
    """

    def __init__(self, config: DeepPrunerConfig | None = None, aggregation: str = "psmnet") -> None:
        super().__init__()
        self.config = config = config or DeepPrunerConfig.preset("best-kitti")
        if aggregation not in ("psmnet", "light"):
            raise ValueError(f"aggregation must be 'psmnet' or 'light', got {aggregation!r}")
        self.feature_extraction = FeatureExtractor(config)
        volume_planes = 2 * config.feature_planes + 1
        self.aggregation: nn.Module = (StackedHourglassAggregation(volume_planes) if aggregation == "psmnet"
                                       else CostAggregator(volume_planes, config.hourglass_planes))
        self._init_execution()

    def factored_volume_convs(self) -> list[tuple[nn.Module, str, int, int]]:
        """(owner, attribute, left planes, sample-dependent planes) of the aggregation's first conv."""
        c = self.config.feature_planes
        first = self.aggregation.stem[0] if isinstance(self.aggregation, StackedHourglassAggregation) \
            else self.aggregation.stem[0][0]
        return [(first, "0", c, c + 1)]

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
            volume = cost_volume(matching[:b], matching[b:], samples, factored=self.execution.factored_volumes,
                                 reference=self.execution.reference_kernels)
            if isinstance(self.aggregation, CostAggregator):
                disparity, _ = self.aggregation(volume, samples)
                del volume
                return upsample_disparity(disparity, cfg.scale).squeeze(1)
            scores = self.aggregation(volume)
            del volume
            # Every full-resolution disparity gets a score, as in PSMNet's regression.
            full = F.interpolate(scores.unsqueeze(1), size=(cfg.max_disp, *left.shape[-2:]), mode="trilinear",
                                 align_corners=False).squeeze(1)
            del scores
            candidates = torch.arange(cfg.max_disp, device=left.device, dtype=full.dtype).view(1, -1, 1, 1)
            return soft_argmax(full, candidates).squeeze(1)
