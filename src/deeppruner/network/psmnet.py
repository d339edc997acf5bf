"""PSMNet (Chang & Chen, "Pyramid Stereo Matching Network", CVPR 2018), stacked-hourglass model.

The authors' ``stackhourglass`` variant with max disparity 192, written for this package so that
their released weights (``psmnet_kitti2015.tar``, MIT licence) load into it and reproduce the
official code's eval-mode output (to float32 rounding):

1. **Features** (1/4 resolution, 32 channels): DeepPrunerBest's feature extractor *is* PSMNet's,
   layer for layer, so :class:`deeppruner.network.features.FeatureExtractor` with the ``best`` config is
   reused (only its first output, the matching features, is used).
2. **Concatenation cost volume** (B, 64, D/4, H/4, W/4) with D = ``max_disp``: for each level
   disparity ``d`` the left features and the right features shifted right by ``d``, both zero in
   the first ``d`` columns (where the right view has no match).
3. **3D aggregation**: a two-block stem (``stem``, ``stem_residual``), three stacked hourglasses
   (strides 2 in disparity, height and width, so H and W must be multiples of 16 and ``max_disp``
   of 16) chained by their skip tensors, each followed by a score head; head ``k``'s scores are the
   sum of its own and those of the heads before it.
4. **Disparity regression**: the (B, 1, D/4, H/4, W/4) scores are upsampled trilinearly
   (``align_corners=False``) to (B, D, H, W), softmax over the D levels, and the expected level
   ``sum_d d * p_d`` is the disparity in input pixels.  In eval mode only the third head's map is
   returned (as the official code does); in training mode all three.

**Uncertainty** (:attr:`PSMNetOutput.uncertainty`, what :meth:`PSMNet.predict` returns second) is
the standard deviation, in pixels, of that final softmax distribution over the 192 levels:
``sqrt(sum_d p_d (d - disparity)^2)``.  PSMNet has no confidence range like DeepPruner's, so this
is the natural spread measure of its output (0 for a one-hot distribution).

Parameter names of the official checkpoint map onto this module layout by
:data:`~deeppruner.network.psmnet_weights.OFFICIAL_NAME_MAP` (:mod:`.psmnet_weights`); loading is strict.

What the command-line tools (``predict``, ``evaluate``, ``benchmark`` via
:mod:`deeppruner.inference`) use, as for a DeepPruner: ``config.variant`` / ``max_disp`` /
``scale`` / ``size_multiple`` / ``min_size`` (no ``patch_match``:
:func:`deeppruner.network.patchmatch.make_patch_match_noise` gives no noise), ``padded_size``,
``predict(left, right, patch_match_noise=...)``, ``weights_source`` and ``parameters()``.  It is
an :class:`~deeppruner.network.execution.Executable`: stage hooks see ``feature_extraction``,
``cost_volume``, ``cost_aggregation`` and ``regression``.
:func:`deeppruner.inference.optimize.optimize_for_inference` (``--precision fp32`` / ``bf16``)
applies unchanged: batch norms folded, fused oneDNN convolutions, channels-last, the
feature net's fused residual adds and the one-channel score heads as matrix products.  Its
factored first 3D convolution does not: the left half of PSMNet's volume is masked per
disparity level (zero in the first ``d`` columns), so it is not constant along the sample axis.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import DeepPrunerConfig
from .execution import Executable
from .features import FeatureExtractor
from .layers import init_weights
from .prediction import PaddedPredictor

__all__ = ["PSMNet", "PSMNetConfig", "PSMNetOutput", "PSMNET_STAGES", "concatenation_volume",
           "regress_disparity"]

PSMNET_STAGES = ("feature_extraction", "cost_volume", "cost_aggregation", "regression")

@dataclass(frozen=True)
class PSMNetConfig:
    """Settings of a PSMNet; the attributes the command-line tools read mirror DeepPrunerConfig's.

    ``variant`` is always ``"psmnet"``; ``max_disp`` is in input pixels (192 for the released
    weights) and must be a multiple of 16 (the cost volume is at 1/4, the hourglasses halve its
    disparity axis twice).
    """

    variant: str = "psmnet"
    max_disp: int = 192
    feature_planes: int = 32

    def __post_init__(self) -> None:
        if self.variant != "psmnet":
            raise ValueError(f"PSMNetConfig.variant must be 'psmnet', got {self.variant!r}")
        if self.max_disp <= 0 or self.max_disp % 16:
            raise ValueError(f"max_disp must be a positive multiple of 16, got {self.max_disp}")

    @property
    def scale(self) -> int:
        """Downsampling factor of the cost volume (4)."""
        return 4

    @property
    def level_max_disp(self) -> int:
        """Number of disparity levels of the cost volume (``max_disp / 4``)."""
        return self.max_disp // 4

    @property
    def size_multiple(self) -> int:
        """Input height and width must be multiples of this: 1/4 features, two hourglass strides."""
        return 16

    @property
    def min_size(self) -> int:
        """Smallest input height and width: the 64-pixel SPP pooling window at 1/4 must fit."""
        return 256

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """Network input size for a ``height`` x ``width`` image: rounded up to
        :attr:`size_multiple`, at least :attr:`min_size` (what ``predict`` pads to)."""
        return DeepPrunerConfig.padded_size(self, height, width)  # type: ignore[arg-type]

    def replace(self, **changes: Any) -> "PSMNetConfig":
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, suitable for checkpoints."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PSMNetConfig":
        """Inverse of :meth:`to_dict`."""
        return cls(**dict(data))

    def feature_config(self) -> DeepPrunerConfig:
        """The DeepPruner config whose feature extractor is PSMNet's (DeepPruner-Best's)."""
        return DeepPrunerConfig(variant="best", feature_planes=self.feature_planes)


@dataclass
class PSMNetOutput:
    """Full-resolution (B, H, W) maps of one PSMNet forward pass, in input pixels.

    ``disparity`` is the third hourglass's regression (the official eval-mode output).  In
    training mode ``stage_disparities`` holds the three heads' maps (first to third, the last
    one is ``disparity``), for the official 0.5/0.7/1.0 loss weighting.  ``uncertainty`` is the
    standard deviation of the final disparity distribution when it was requested, else None.
    """

    disparity: torch.Tensor
    uncertainty: torch.Tensor | None = None
    stage_disparities: tuple[torch.Tensor, ...] = ()
    intermediates: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- building blocks

def conv_bn_3d(in_planes: int, out_planes: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    """3x3x3 convolution (``stride`` on all three axes, padding 1) + batch norm (+ ReLU)."""
    layers: list[nn.Module] = [nn.Conv3d(in_planes, out_planes, 3, stride=stride, padding=1, bias=False),
                               nn.BatchNorm3d(out_planes)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def deconv_bn_3d(in_planes: int, out_planes: int) -> nn.Sequential:
    """Transposed 3x3x3 convolution doubling all three axes + batch norm (no activation)."""
    return nn.Sequential(nn.ConvTranspose3d(in_planes, out_planes, 3, stride=2, padding=1, output_padding=1,
                                            bias=False),
                         nn.BatchNorm3d(out_planes))


class StackedHourglass(nn.Module):
    """One PSMNet hourglass: 1/4 -> 1/8 -> 1/16 -> 1/8 -> 1/4 of the cost-volume level.

    ``forward(x, skip_16, skip_8)`` returns ``(out, merged_8, decoded_8)``: ``out`` the 1/4
    output (before the caller adds the stem), ``merged_8`` the 1/8 encoder tensor (ReLU'd,
    with the previous hourglass's ``decoded_8`` added in when given) and ``decoded_8`` the 1/8
    decoder tensor.  ``skip_16`` (when given) replaces ``merged_8`` as the decoder's shortcut;
    the official model passes the first hourglass's ``merged_8`` to the second and third.
    """

    def __init__(self, planes: int = 32) -> None:
        super().__init__()
        wide = planes * 2
        self.encode1 = conv_bn_3d(planes, wide, stride=2)
        self.merge1 = conv_bn_3d(wide, wide, relu=False)
        self.encode2 = conv_bn_3d(wide, wide, stride=2)
        self.bottleneck = conv_bn_3d(wide, wide)
        self.decode1 = deconv_bn_3d(wide, wide)
        self.decode2 = deconv_bn_3d(wide, planes)

    def forward(self, x: torch.Tensor, shortcut_8: torch.Tensor | None,
                previous_8: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """See the class docstring (``shortcut_8`` = official ``presqu``, ``previous_8`` = ``postsqu``)."""
        merged = self.merge1(self.encode1(x))
        merged = torch.relu(merged + previous_8 if previous_8 is not None else merged)
        deep = self.bottleneck(self.encode2(merged))
        decoded = torch.relu(self.decode1(deep) + (shortcut_8 if shortcut_8 is not None else merged))
        return self.decode2(decoded), merged, decoded


def score_head(planes: int = 32) -> nn.Sequential:
    """conv-bn-ReLU then a 3x3x3 convolution to one matching-score channel."""
    return nn.Sequential(conv_bn_3d(planes, planes), nn.Conv3d(planes, 1, 3, padding=1, bias=False))


def concatenation_volume(left: torch.Tensor, right: torch.Tensor, levels: int) -> torch.Tensor:
    """(B, 2C, levels, H, W): left features and right features shifted by each level disparity.

    At level ``d`` the first ``d`` columns are zero in both halves (official PSMNet).
    """
    b, c, h, w = left.shape
    layout = torch.channels_last_3d if left.dim() == 4 and not left.is_contiguous() \
        and left.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format
    volume = left.new_zeros((b, 2 * c, levels, h, w)).contiguous(memory_format=layout)
    for d in range(min(levels, w)):
        volume[:, :c, d, :, d:] = left[:, :, :, d:]
        volume[:, c:, d, :, d:] = right[:, :, :, :w - d]
    return volume


def regress_disparity(scores: torch.Tensor, max_disp: int, size: tuple[int, int],
                      with_spread: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Soft-argmin of (B, 1, D/4, h, w) scores upsampled to (B, D, H, W): (B, H, W) disparity.

    With ``with_spread`` also the distribution's standard deviation (B, H, W), else None.
    """
    full = F.interpolate(scores.float(), size=(max_disp, size[0], size[1]), mode="trilinear",
                         align_corners=False).squeeze(1)
    probability = torch.softmax(full, dim=1)
    del full
    levels = torch.arange(max_disp, dtype=probability.dtype, device=probability.device).view(1, -1, 1, 1)
    disparity = torch.sum(probability * levels, dim=1, keepdim=True)
    spread = None
    if with_spread:
        spread = torch.sum(probability * (levels - disparity).square(), dim=1).clamp_min(0).sqrt()
    return disparity.squeeze(1), spread


# ----------------------------------------------------------------------------- the network

class PSMNet(Executable, PaddedPredictor, nn.Module):
    """PSMNet, stacked-hourglass variant; ``forward(left, right)`` -> :class:`PSMNetOutput`."""

    def __init__(self, config: PSMNetConfig | None = None) -> None:
        super().__init__()
        self._init_execution()
        self.config = config = config or PSMNetConfig()
        c = config.feature_planes
        self.feature_extraction = FeatureExtractor(config.feature_config())
        self.stem = nn.Sequential(conv_bn_3d(2 * c, 32), conv_bn_3d(32, 32))
        self.stem_residual = nn.Sequential(conv_bn_3d(32, 32), conv_bn_3d(32, 32, relu=False))
        self.hourglasses = nn.ModuleList(StackedHourglass(32) for _ in range(3))
        self.heads = nn.ModuleList(score_head(32) for _ in range(3))
        init_weights(self)  # as the official code: transposed convolutions keep PyTorch's default
        self.weights_source = "random initialisation"

    def forward(self, left: torch.Tensor, right: torch.Tensor, return_uncertainty: bool = False,
                return_intermediates: bool = False) -> PSMNetOutput:
        """Run on ImageNet-normalised (B, 3, H, W) images (H, W multiples of 16, at least 256)."""
        self._check_input(left, right)
        cfg = self.config
        b = left.shape[0]
        inter: dict[str, Any] = {}
        with self._stage("feature_extraction"):
            if self.training:
                feat_left = self.feature_extraction(left)[0]
                feat_right = self.feature_extraction(right)[0]
            else:
                both = self.feature_extraction(torch.cat((left, right), dim=0))[0]
                feat_left, feat_right = both[:b], both[b:]
        if return_intermediates:
            inter["features_left"] = [feat_left]
            inter["features_right"] = [feat_right]
        with self._stage("cost_volume"):
            volume = concatenation_volume(feat_left, feat_right, cfg.level_max_disp)
        del feat_left, feat_right
        with self._stage("cost_aggregation"):
            scores = self._aggregate(volume)
        del volume
        size = (left.shape[-2], left.shape[-1])
        if return_intermediates:
            inter["scores"] = scores
        with self._stage("regression"):
            if self.training:
                stages = tuple(regress_disparity(s, cfg.max_disp, size)[0] for s in scores)
                spread = regress_disparity(scores[-1], cfg.max_disp, size, True)[1] \
                    if return_uncertainty else None
                return PSMNetOutput(stages[-1], spread, stages, inter)
            disparity, spread = regress_disparity(scores[-1], cfg.max_disp, size, return_uncertainty)
        return PSMNetOutput(disparity, spread, (disparity,), inter)

    def _aggregate(self, volume: torch.Tensor) -> list[torch.Tensor]:
        """The three heads' accumulated (B, 1, D/4, H/4, W/4) scores for a concatenation volume."""
        stem = self.stem(volume)
        stem = self.stem_residual(stem) + stem
        outs = []
        x, first_merged, previous = stem, None, None
        for k, hourglass in enumerate(self.hourglasses):
            out, merged, decoded = hourglass(x, first_merged, previous)
            if k == 0:
                first_merged = merged
            previous = decoded
            x = out + stem
            outs.append(x)
        scores = []
        total: torch.Tensor | None = None
        for head, out in zip(self.heads, outs):
            s = head(out)
            total = s if total is None else s + total
            scores.append(total)
        return scores

    def _network_name(self) -> str:
        return "PSMNet"

    # ------------------------------------------------------------------ numpy API (as DeepPruner's)
    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray, patch_match_noise: Any = None,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty (float32 HxW, input pixels) for uint8 HxWx3 images of any size.

        As :meth:`deeppruner.DeepPruner.predict`: zero-padding of the normalised images at the
        top and on the right up to :meth:`padded_size`, outputs cropped back, eval mode under
        ``torch.inference_mode``.  The uncertainty is the standard deviation of the final
        disparity distribution (see the module docstring).  ``patch_match_noise`` exists for
        the command-line tools' common call and, like ``seed``, is ignored (PSMNet draws no
        random numbers).
        """
        return self._predict_padded(left_rgb, right_rgb,
                                    lambda left, right: self(left, right, return_uncertainty=True))
