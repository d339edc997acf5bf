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
from .refinement import upsample_disparity


def _conv3d_bn(in_planes: int, out_planes: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv3d(in_planes, out_planes, 3, stride=stride, padding=1, bias=False),
                               nn.BatchNorm3d(out_planes)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _deconv3d_bn(in_planes: int, out_planes: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose3d(in_planes, out_planes, 3, stride=2, padding=1, output_padding=1,
                                            bias=False), nn.BatchNorm3d(out_planes))


class _Hourglass(nn.Module):
    """One PSMNet hourglass: two stride-2 stages over (D, H, W), skips from the previous one."""

    def __init__(self, planes: int) -> None:
        super().__init__()
        self.down1 = _conv3d_bn(planes, planes * 2, stride=2)
        self.down1b = _conv3d_bn(planes * 2, planes * 2, relu=False)
        self.down2 = _conv3d_bn(planes * 2, planes * 2, stride=2)
        self.down2b = _conv3d_bn(planes * 2, planes * 2)
        self.up1 = _deconv3d_bn(planes * 2, planes * 2)
        self.up2 = _deconv3d_bn(planes * 2, planes)

    def forward(self, x: torch.Tensor, pre_skip: torch.Tensor | None, post_skip: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns (output, pre, post); ``pre``/``post`` feed the next hourglass's skips."""
        pre = self.down1b(self.down1(x))
        pre = torch.relu(pre + post_skip if post_skip is not None else pre)
        deep = self.down2b(self.down2(pre))
        post = self.up1(deep)
        post = torch.relu(post + (pre_skip if pre_skip is not None else pre))
        return self.up2(post), pre, post


class StackedHourglassAggregation(nn.Module):
    """PSMNet's 3D aggregation: stem, three stacked hourglasses, summed per-stage scores.

    Maps a (B, C, D, h, w) volume to (B, D, h, w) matching scores (inference path: the three
    score heads are summed, as PSMNet does at test time).
    """

    def __init__(self, volume_planes: int, planes: int = 32) -> None:
        super().__init__()
        self.stem = nn.Sequential(_conv3d_bn(volume_planes, planes), _conv3d_bn(planes, planes))
        self.stem_res = nn.Sequential(_conv3d_bn(planes, planes), _conv3d_bn(planes, planes, relu=False))
        self.hourglasses = nn.ModuleList([_Hourglass(planes) for _ in range(3)])
        self.heads = nn.ModuleList([nn.Sequential(_conv3d_bn(planes, planes),
                                                  nn.Conv3d(planes, 1, 3, padding=1, bias=False))
                                    for _ in range(3)])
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
