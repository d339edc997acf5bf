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
    layout = torch.channels_last_3d if _is_channels_last(left) else torch.contiguous_format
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
    """The concatenation volume of :func:`sparse_cost_volume`, described instead of built.

    Of its channels, the left features and the ``extras`` are the same for every sample:
    :meth:`constant` gives them once, (B, C + sum(C_e), H, W), left features first.
    :meth:`varying` builds the rest, (B, C + 1, S, H, W): the warped right features and the
    sample disparity.  A convolution over the volume splits into a 3D convolution of the
    varying part plus 2D convolutions of the constant part (see
    :class:`deeppruner.inference.optimize.FactoredConv3d`), which skips most of the work and memory of
    the dense volume; :meth:`dense` builds the dense volume for any other consumer.  Nothing
    is stored but references to the inputs, so the consumer's temporaries are freed as soon
    as it has used them.
    """

    left: torch.Tensor
    right: torch.Tensor
    samples: torch.Tensor
    extras: tuple[torch.Tensor, ...] = ()

    @property
    def left_planes(self) -> int:
        """Number of left-feature channels C (the dense volume's first C channels)."""
        return self.left.shape[1]

    @property
    def dtype(self) -> torch.dtype:
        """Element type of the volume."""
        return self.left.dtype

    @property
    def shape(self) -> torch.Size:
        """Shape of the dense volume, (B, C_total, S, H, W)."""
        b, c, h, w = self.left.shape
        return torch.Size((b, 2 * c + 1 + sum(e.shape[1] for e in self.extras), self.samples.shape[1], h, w))

    def constant(self) -> torch.Tensor:
        """The sample-independent channels, (B, C + sum(C_e), H, W)."""
        return torch.cat((self.left, *self.extras), dim=1) if self.extras else self.left

    def varying(self) -> torch.Tensor:
        """The sample-dependent channels, (B, C + 1, S, H, W), channels-last if ``left`` is."""
        b, c, h, w = self.left.shape
        layout = torch.channels_last_3d if _is_channels_last(self.left) else torch.contiguous_format
        out = torch.empty(b, c + 1, self.samples.shape[1], h, w, dtype=self.left.dtype, device=self.left.device,
                          memory_format=layout)
        _fill_sample_dependent(self.right, self.samples.to(self.left.dtype), out)
        return out

    def dense(self) -> torch.Tensor:
        """The equivalent :func:`sparse_cost_volume` tensor."""
        return sparse_cost_volume(self.left, self.right, self.samples, *self.extras)


def factored_cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                         *extras: torch.Tensor) -> FactoredVolume:
    """:func:`sparse_cost_volume` as a :class:`FactoredVolume` (nothing is computed yet)."""
    return FactoredVolume(left, right, samples, tuple(extras))


def cost_volume(left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor, *extras: torch.Tensor,
                factored: bool = False, reference: bool = False) -> torch.Tensor | FactoredVolume:
    """The concatenation volume for a cost-volume network: dense, or factored when its first
    convolution takes a :class:`FactoredVolume` (``factored``)."""
    if factored:
        return factored_cost_volume(left, right, samples, *extras)
    return sparse_cost_volume(left, right, samples, *extras, reference=reference)


def _is_channels_last(tensor: torch.Tensor) -> bool:
    return tensor.dim() == 4 and tensor.is_contiguous(memory_format=torch.channels_last) \
        and not tensor.is_contiguous()
