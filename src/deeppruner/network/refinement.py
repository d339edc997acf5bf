"""Image-guided refinement (paper section 3.3).

A light 2D network refines the aggregated disparity with left-image features from the
feature extractor.  Best refines once at 1/2 resolution; Fast refines at 1/4 and again at 1/2.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .layers import conv_bn, conv_relu, full_precision, init_weights


def upsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """Bilinear upsampling by ``factor`` with disparities rescaled to the finer level's pixels."""
    return F.interpolate(disparity * factor, scale_factor=(factor, factor), mode="bilinear",
                         align_corners=False)


class RefinementStage(nn.Module):
    """Six dilated conv layers predicting a residual added to the input disparity (then ReLU)."""

    def __init__(self, in_planes: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            conv_bn(in_planes, 32, 3, act="lrelu"),
            conv_bn(32, 32, 3, act="lrelu"),
            conv_bn(32, 32, 3, act="lrelu"),
            conv_bn(32, 16, 3, dilation=2, act="lrelu"),
            conv_bn(16, 16, 3, dilation=4, act="lrelu"),
            conv_bn(16, 16, 3, act="lrelu"),
        )
        self.head = nn.Conv2d(16, 1, 3, padding=1, bias=False)
        init_weights(self)

    def forward(self, features: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
        """Refine ``disparity`` (B, 1, H, W) given guidance ``features`` that already include it."""
        return torch.relu(self.head(self.body(features)) + disparity)


class Refinement(nn.Module):
    """All refinement stages, with the 5x5 convolutions that prepare the aggregation outputs."""

    def __init__(self, guidance_planes: Sequence[int], aggregation_samples: int) -> None:
        super().__init__()
        self.disparity_conv = conv_relu(1, 1, 5)
        self.feature_conv = conv_bn(aggregation_samples, aggregation_samples, 5, act="lrelu", bias=True)
        first = RefinementStage(guidance_planes[0] + aggregation_samples + 1)
        self.stages = nn.ModuleList([first] + [RefinementStage(p + 1) for p in guidance_planes[1:]])

    def forward(self, disparity: torch.Tensor, logits: torch.Tensor, guidance: Sequence[torch.Tensor]
                ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Refine the aggregation output.

        Args:
            disparity: (B, 1, h, w) aggregated disparity at the cost-volume level.
            logits: (B, S, h, w) aggregation scores.
            guidance: left features for each stage, coarse first (the first at 2h x 2w, each
                next one twice as large).

        Returns:
            The upsampled, convolved aggregation disparity (B, 1, 2h, 2w) and the output of each
            stage at its own level.
        """
        with full_precision(disparity):
            coarse = self.disparity_conv(upsample_disparity(disparity, 2))
        scores = self.feature_conv(F.interpolate(logits, scale_factor=(2, 2), mode="bilinear",
                                                 align_corners=False))
        current = coarse
        outputs: list[torch.Tensor] = []
        for index, (stage, features) in enumerate(zip(self.stages, guidance)):
            if index == 0:
                stage_input = torch.cat((features, scores, current), dim=1)
            else:
                current = upsample_disparity(current, 2)
                stage_input = torch.cat((features, current), dim=1)
            current = stage(stage_input, current)
            outputs.append(current)
        return coarse, outputs
