"""Sparse cost volumes: features of both views at a few disparity samples per pixel."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .warping import warp_right


def sparse_cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                       *extras: torch.Tensor, reference: bool = False) -> torch.Tensor:
    """Concatenation volume (B, 2C + 1 + sum(extras' C), S, H, W) over S disparity samples.

    Channels are the left features, the right features warped by each sample (zero where the
    sample points outside the right image), the sample disparity itself, then each of
    ``extras`` (B, C_e, H, W), repeated along the sample axis.  ``samples`` is (B, S, H, W).

    The default implementation writes every part straight into one preallocated volume (in
    ``channels_last_3d`` layout when ``left`` is channels-last, for the 3D convolutions that
    follow); ``reference=True`` is the plain expand-and-concatenate version.
    """
    b, c, h, w = left.shape
    s = samples.shape[1]
    samples = samples.to(left.dtype)
    if reference:
        parts = [left.unsqueeze(2).expand(b, c, s, h, w), warp_right(right, samples, reference=True),
                 samples.unsqueeze(1)]
        parts += [e.unsqueeze(2).expand(-1, -1, s, -1, -1) for e in extras]
        return torch.cat(parts, dim=1)
    planes = 2 * c + 1 + sum(e.shape[1] for e in extras)
    channels_last = left.dim() == 4 and left.is_contiguous(memory_format=torch.channels_last) \
        and not left.is_contiguous()
    layout = torch.channels_last_3d if channels_last else torch.contiguous_format
    volume = torch.empty(b, planes, s, h, w, dtype=left.dtype, device=left.device, memory_format=layout)
    volume[:, :c] = left.unsqueeze(2)
    _fill_sample_dependent(right, samples, volume[:, c:2 * c + 1])
    start = 2 * c + 1
    for e in extras:
        volume[:, start:start + e.shape[1]] = e.unsqueeze(2)
        start += e.shape[1]
    return volume


def _fill_sample_dependent(right: torch.Tensor, samples: torch.Tensor, out: torch.Tensor) -> None:
    """Write the warped right features and the sample disparity into ``out`` (B, C + 1, S, H, W)."""
    c = right.shape[1]
    warp_right(right, samples, out=out[:, :c])
    out[:, c] = samples


@dataclass
class FactoredVolume:
    """A concatenation volume stored as its sample-independent and sample-dependent channels.

    Of the channels of :func:`sparse_cost_volume`, the left features and the ``extras`` are
    the same for every sample: ``constant`` holds them once, (B, C + sum(C_e), H, W), left
    features first.  ``varying`` (B, C + 1, S, H, W) holds the warped right features and the
    sample disparity.  A convolution over the volume splits into a 3D convolution of
    ``varying`` plus 2D convolutions of ``constant`` (see
    :class:`deeppruner.optimize.FactoredConv3d`), which skips most of the work and memory of
    the dense volume; :meth:`dense` rebuilds the dense volume for any other consumer.
    """

    constant: torch.Tensor
    varying: torch.Tensor
    left_planes: int

    @property
    def dtype(self) -> torch.dtype:
        """Element type of both parts."""
        return self.varying.dtype

    @property
    def shape(self) -> torch.Size:
        """Shape of the dense volume, (B, C_total, S, H, W)."""
        b, cv, s, h, w = self.varying.shape
        return torch.Size((b, self.constant.shape[1] + cv, s, h, w))

    def dense(self) -> torch.Tensor:
        """The equivalent :func:`sparse_cost_volume` tensor (same channel order)."""
        b, _, s, h, w = self.varying.shape
        c = self.left_planes
        parts = [self.constant[:, :c].unsqueeze(2).expand(b, c, s, h, w), self.varying]
        if self.constant.shape[1] > c:
            rest = self.constant[:, c:]
            parts.append(rest.unsqueeze(2).expand(b, rest.shape[1], s, h, w))
        return torch.cat(parts, dim=1)


def factored_cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                         *extras: torch.Tensor) -> FactoredVolume:
    """:func:`sparse_cost_volume` without repeating its sample-independent channels S times."""
    b, c, h, w = left.shape
    s = samples.shape[1]
    samples = samples.to(left.dtype)
    channels_last = left.is_contiguous(memory_format=torch.channels_last) and not left.is_contiguous()
    layout = torch.channels_last_3d if channels_last else torch.contiguous_format
    varying = torch.empty(b, c + 1, s, h, w, dtype=left.dtype, device=left.device, memory_format=layout)
    _fill_sample_dependent(right, samples, varying)
    constant = torch.cat((left, *extras), dim=1) if extras else left
    return FactoredVolume(constant, varying, c)
