"""A small learned fusion of a combined model's maps (after the networks and the median filter).

The default model runs two networks (Best and Fast), keeps each pixel from the one with the
narrower confidence range and median-filters that map.  The two networks fail in different
places, and the pick by range width keeps the better value far less often than an oracle
would (``benchmarks/NOTES_train.md``).  :class:`FusionNet` looks at every candidate at once —
the filtered map and each network's own map, their range widths and how well the right image
matches the left at each of them (per pixel and, with ``ncc_window``, over a patch) — and predicts per pixel a soft choice among the candidates
plus a small bounded correction.  It is trained on synthetic pairs only (``recipes/train_fusion.py``).

Layout: images (B, 3, H, W) with 8-bit values (0-255); ``disparities`` and ``uncertainties``
(B, M, H, W) in input pixels, candidate 0 being the filtered map; output (B, 1, H, W) pixels.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["EMBEDDED_FUSION", "FusionConfig", "FusionNet", "embedded_fusion_path", "load_fusion", "photometric_error",
           "save_fusion", "warp_right", "windowed_ncc"]

EMBEDDED_FUSION = "fusion_best_fast.pt"
"""File name in ``deeppruner/assets`` of the fusion trained on the embedded Best + Fast maps."""


@dataclass(frozen=True)
class FusionConfig:
    """Shape of :class:`FusionNet`.

    * ``candidates``: maps fused (the filtered map, then each network's; 3 for Best + Fast).
    * ``channels``: width of every hidden layer.
    * ``dilations``: one residual block per entry, its first convolution dilated so (1, 2, 4, 8,
      16, 1) sees about 130 px around each pixel at full resolution.
    * ``max_correction``: bound (px) of the additive correction (``tanh``-limited), so the output
      stays within a few pixels of the candidates' blend; 0 switches it off (the head keeps its
      unused correction channel, so weights trained with a correction load either way).
    * ``scale``: the residual blocks run at 1/``scale`` of the input resolution (average-pooled),
      their output upsampled and refined by one more block at full resolution; 1 runs them all at
      full resolution.  At 2 the blocks cost a quarter and see twice the context.
    * ``ncc_window``: 0 (off) or an odd window size k >= 3: also feed, per candidate, the
      zero-mean normalised cross-correlation of k x k grey patches (:func:`windowed_ncc`) and the
      left image's local contrast.  Unlike the one-pixel RGB error it ignores a gain and an
      offset between the views and averages out sensor noise.
    """

    candidates: int = 3
    channels: int = 32
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 1)
    max_correction: float = 2.0
    scale: int = 1
    ncc_window: int = 0

    def __post_init__(self) -> None:
        if (self.candidates < 1 or self.channels < 1 or not self.dilations or min(self.dilations) < 1
                or self.max_correction < 0 or self.scale < 1):
            raise ValueError(f"FusionConfig: candidates, channels, dilations and scale must be >= 1 and "
                             f"max_correction >= 0, got {self}")
        if self.ncc_window != 0 and (self.ncc_window < 3 or self.ncc_window % 2 == 0):
            raise ValueError(f"FusionConfig: ncc_window must be 0 or an odd size >= 3, got {self.ncc_window}")
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))


def warp_right(right: torch.Tensor, disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``right`` (B, C, H, W) sampled at ``x - disparity`` ((B, 1, H, W) px) for every pixel.

    Bilinear (sub-pixel), the border replicated.  Returns the warped image (B, C, H, W) and a
    (B, 1, H, W) boolean mask of the pixels whose match lies inside the image (``x - d >= 0``).
    """
    b, _, h, w = right.shape
    column = torch.arange(w, dtype=right.dtype, device=right.device).view(1, 1, w) - disparity[:, 0]
    row = torch.arange(h, dtype=right.dtype, device=right.device).view(1, h, 1).expand(b, h, w)
    # grid_sample wants x and y in [-1, 1] with align_corners=True mapping -1/1 to the end pixels
    grid = torch.stack([2.0 * column / max(w - 1, 1) - 1.0, 2.0 * row / max(h - 1, 1) - 1.0], -1)
    sampled = F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return sampled, (column >= 0).unsqueeze(1)


def photometric_error(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """Mean absolute RGB difference between ``left`` and ``right`` sampled at ``x - disparity``.

    ``left``, ``right``: (B, 3, H, W) scaled to [0, 1]; ``disparity``: (B, 1, H, W) px.  The right
    image is sampled as :func:`warp_right` does; where ``x - d`` falls left of the image no match
    exists, and the error there is 1, the largest a [0, 1] image can give.  Returns (B, 1, H, W).
    """
    sampled, inside = warp_right(right, disparity)
    error = (left - sampled).abs().mean(1, keepdim=True)
    return torch.where(inside, error, torch.ones_like(error))


NCC_FLOOR = (2.0 / 255.0) ** 2
"""Variance (of [0, 1] grey values) added under the square roots of :func:`windowed_ncc`, so that
flat patches, whose correlation is noise, score near 0 instead of anywhere in [-1, 1]."""


def windowed_ncc(left: torch.Tensor, right: torch.Tensor, disparities: torch.Tensor,
                 window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-mean normalised cross-correlation of ``window`` x ``window`` grey patches of ``left``
    and of ``right`` warped by each of the ``disparities`` (:func:`warp_right`).

    ``left``, ``right``: (B, 3, H, W) in [0, 1]; ``disparities``: (B, M, H, W) px, M candidate
    maps.  Each neighbour is warped by its own disparity (warp, then compare), which equals
    shifting the patch where the map is locally constant.  Window means at the border average
    only the pixels inside the image.  The variances get :data:`NCC_FLOOR` added, so the score is
    in (-1, 1), near 0 on flat patches, and it is -1 where the match falls left of the image.
    Returns the (B, M, H, W) scores and the left image's local contrast (standard deviation of
    its patch), (B, 1, H, W).
    """
    def means(x: torch.Tensor) -> torch.Tensor:
        return F.avg_pool2d(x, window, stride=1, padding=window // 2, count_include_pad=False)

    grey_left, grey_right = left.mean(1, keepdim=True), right.mean(1, keepdim=True)
    warped = [warp_right(grey_right, disparities[:, k:k + 1]) for k in range(disparities.shape[1])]
    sampled = torch.cat([w for w, _ in warped], 1)
    inside = torch.cat([i for _, i in warped], 1)
    # the left patch's moments once for every candidate
    ml, ll = means(torch.cat([grey_left, grey_left * grey_left], 1)).split(1, 1)
    mr, rr, lr = means(torch.cat([sampled, sampled * sampled, grey_left * sampled], 1)).chunk(3, 1)
    var_l, var_r = (ll - ml * ml).clamp_min(0.0), (rr - mr * mr).clamp_min(0.0)
    score = (lr - ml * mr) / torch.sqrt((var_l + NCC_FLOOR) * (var_r + NCC_FLOOR))
    return torch.where(inside, score, -torch.ones_like(score)), var_l.sqrt()


class _Block(nn.Module):
    """Two 3x3 convolutions (the first dilated) with a skip connection."""

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.wide = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.local = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        return F.leaky_relu(x + self.local(F.leaky_relu(self.wide(x), 0.1)), 0.1)


class FusionNet(nn.Module):
    """Per pixel, a softmax blend of the candidate disparities plus a bounded correction.

    Freshly built, it adds no correction and blends the candidates with weight e^2 / (e^2 + M - 1)
    on the first (0.79 of three; the head starts at zero with a bias towards candidate 0), so
    training starts near the filtered map.
    """

    def __init__(self, config: FusionConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else FusionConfig()
        m, c = self.config.candidates, self.config.channels
        # inputs: left RGB, each candidate's photometric error, candidate 0's disparity, the other
        # candidates relative to it, every candidate's range width; with ncc_window, each
        # candidate's patch correlation and the left image's contrast
        extra = m + 1 if self.config.ncc_window else 0
        self.stem = nn.Conv2d(3 + m + 1 + (m - 1) + m + extra, c, 3, padding=1)
        self.blocks = nn.Sequential(*[_Block(c, d) for d in self.config.dilations])
        if self.config.scale > 1:
            # the pooled path loses pixel-exact edges; a full-resolution block on the sum of the
            # stem's features and the upsampled blocks' lets them through again
            self.refine = _Block(c, 1)
        self.head = nn.Conv2d(c, m + 1, 3, padding=1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        with torch.no_grad():
            self.head.bias[0] = 2.0 if m > 1 else 0.0

    def forward(self, left: torch.Tensor, right: torch.Tensor, disparities: torch.Tensor,
                uncertainties: torch.Tensor) -> torch.Tensor:
        """Fuse (B, M, H, W) candidate ``disparities`` with their ``uncertainties`` (px) for the
        8-bit (B, 3, H, W) ``left`` / ``right`` pair; returns the (B, 1, H, W) disparity (px)."""
        m = self.config.candidates
        if disparities.shape[1] != m or uncertainties.shape != disparities.shape:
            raise ValueError(f"FusionNet: expected {m} candidate maps and uncertainties of one shape, got "
                             f"{tuple(disparities.shape)} and {tuple(uncertainties.shape)}")
        left, right = left.float() / 255.0, right.float() / 255.0
        disparities, uncertainties = disparities.float(), uncertainties.float()
        first = disparities[:, :1]
        errors = torch.cat([photometric_error(left, right, disparities[:, k:k + 1]) for k in range(m)], 1)
        # fixed scales bring every input to about unit size: errors are fractions of the 8-bit
        # range, disparities tens of pixels, range widths up to tens of pixels
        relative = ((disparities[:, 1:] - first) / 4.0).clamp(-3.0, 3.0)
        inputs = [left - 0.5, errors * 4.0, first / 64.0, relative, uncertainties / 10.0]
        if self.config.ncc_window:
            scores, contrast = windowed_ncc(left, right, disparities, self.config.ncc_window)
            # contrast of [0, 1] grey patches is mostly under 0.15
            inputs += [scores, contrast * 8.0]
        x = torch.cat(inputs, 1)
        features = F.leaky_relu(self.stem(x), 0.1)
        s = self.config.scale
        if s > 1:
            coarse = self.blocks(F.avg_pool2d(features, s, ceil_mode=True))
            up = F.interpolate(coarse, size=features.shape[-2:], mode="bilinear", align_corners=False)
            features = self.refine(features + up)
        else:
            features = self.blocks(features)
        # float32 from here: under bfloat16 autocast the weights would keep 3 significant digits,
        # moving a 100 px blend by up to about 0.4 px
        y = self.head(features).float()
        blend = (torch.softmax(y[:, :m], 1) * disparities).sum(1, keepdim=True)
        bound = self.config.max_correction
        if bound == 0:
            return blend
        return blend + bound * torch.tanh(y[:, m:] / bound)


def embedded_fusion_path() -> Path:
    """Where the embedded fusion weights are installed (``deeppruner/assets``)."""
    from importlib import resources

    return Path(str(resources.files("deeppruner") / "assets" / EMBEDDED_FUSION))


def save_fusion(model: FusionNet, path: str | os.PathLike[str]) -> None:
    """Write ``model``'s config and weights to ``path`` (read back by :func:`load_fusion`)."""
    torch.save({"fusion_config": asdict(model.config), "state_dict": model.state_dict()}, path)


def load_fusion(path: str | os.PathLike[str] | None = None, device: str = "cpu") -> FusionNet:
    """A :class:`FusionNet` in eval mode from ``path`` (default: the embedded file).

    Raises :class:`~deeppruner.DeepPrunerInputError` (one line naming the file) for a missing,
    unreadable or mismatched file.  Loads with ``weights_only=True``.
    """
    from ..errors import DeepPrunerInputError

    path = Path(path) if path is not None else embedded_fusion_path()
    if not path.is_file():
        raise DeepPrunerInputError(f"{path}: no such fusion weights file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
        model = FusionNet(FusionConfig(**data["fusion_config"]))
        model.load_state_dict(data["state_dict"])
    except Exception as error:  # any unreadable or foreign file: one line, no traceback
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise DeepPrunerInputError(f"{path}: not a fusion weights file ({first})") from None
    return model.to(device).eval()
