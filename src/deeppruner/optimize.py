"""Inference-only rewrites of a DeepPruner model that keep its outputs (float rounding aside).

:func:`optimize_for_inference` returns an optimised copy; the original model is untouched, so
the plain network stays available for checks and timings (``deeppruner benchmark --plain``).
The rewrites, each measured in ``benchmarks/NOTES_perf.md``:

* :func:`fuse_batchnorm` folds every eval-mode batch norm into the convolution before it.
* :class:`InferenceConv` runs each folded convolution with its following activation fused,
  always through oneDNN on the CPU.  PyTorch's own kernel choice sends 5-D volumes whose
  ``N*C*D*H`` is below 20480 (e.g. the cost aggregation's 9-sample, 16-channel volume) to a
  slow native kernel; the heuristic was written for 4-D inputs.
* ``channels_last`` keeps feature maps and volumes in NHWC / NDHWC, the layout oneDNN computes
  in, which removes a reorder before and after every convolution.
* ``dtype=torch.bfloat16`` runs the convolutions (only) in bfloat16 on CPUs with AVX-512-BF16 /
  AMX; disparities, PatchMatch and soft-argmax stay float32 because bfloat16's 8-bit
  mantissa cannot hold a disparity to a pixel above 128.  This one changes outputs: its
  cost is measured as EPE against float32.
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["InferenceConv", "fuse_batchnorm", "onednn_available", "optimize_for_inference"]

_CONVS = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def onednn_available() -> bool:
    """Whether the fused oneDNN convolution operators of this PyTorch build can be used."""
    try:
        return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")
    except (AttributeError, RuntimeError):
        return False


def _fold(conv: nn.Module, bn: nn.Module) -> nn.Module:
    """A copy of ``conv`` computing ``bn(conv(x))`` with eval-mode statistics."""
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
    shift = bn.bias.detach() - bn.running_mean * scale
    fused = copy.deepcopy(conv)
    # Output channels are dim 0 of a convolution's weight, dim 1 of a transposed one's.
    out_dim = 1 if isinstance(conv, nn.ConvTranspose3d) else 0
    shape = [1] * conv.weight.dim()
    shape[out_dim] = -1
    fused.weight = nn.Parameter(conv.weight.detach() * scale.view(shape), requires_grad=False)
    bias = conv.bias.detach() if conv.bias is not None else torch.zeros_like(shift)
    fused.bias = nn.Parameter(bias * scale + shift, requires_grad=False)
    return fused


def fuse_batchnorm(model: nn.Module) -> nn.Module:
    """Copy of ``model`` with every convolution -> batch norm pair of an ``nn.Sequential`` folded.

    The batch norm is replaced by ``nn.Identity`` so module indices (and the rest of the
    network) stay as they were.  Only valid for inference: the copy is in eval mode.
    """
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if not isinstance(module, nn.Sequential):
            continue
        names = list(module._modules)
        for first, second in zip(names, names[1:]):
            conv, bn = module._modules[first], module._modules[second]
            if isinstance(conv, _CONVS) and isinstance(bn, _NORMS) and bn.track_running_stats:
                module._modules[first] = _fold(conv, bn)
                module._modules[second] = nn.Identity()
    return fused


def _activation_attr(act: nn.Module | None) -> tuple[str, list[float]]:
    if act is None:
        return "none", []
    if isinstance(act, nn.ReLU):
        return "relu", []
    if isinstance(act, nn.LeakyReLU):
        return "leaky_relu", [act.negative_slope]
    raise TypeError(f"cannot fuse activation {type(act).__name__}")


class InferenceConv(nn.Module):
    """A (BN-folded) convolution plus optional ReLU / leaky ReLU, run as one oneDNN call.

    Inputs are converted to the module's layout (``channels_last``) and, with ``dtype``
    bfloat16, computed in bfloat16 and returned as float32.  Without oneDNN (or off the CPU)
    it falls back to the ordinary functional convolution, with the same results.
    """

    def __init__(self, conv: nn.Module, activation: nn.Module | None = None, channels_last: bool = True,
                 dtype: torch.dtype = torch.float32, onednn: bool = True) -> None:
        super().__init__()
        if not isinstance(conv, _CONVS):
            raise TypeError(f"expected a 2D/3D convolution, got {type(conv).__name__}")
        self.transposed = isinstance(conv, nn.ConvTranspose3d)
        self.dims = conv.weight.dim() - 2
        self.stride, self.padding, self.dilation = list(conv.stride), list(conv.padding), list(conv.dilation)
        self.output_padding = list(getattr(conv, "output_padding", [0] * self.dims))
        self.groups = conv.groups
        self.attr, self.scalars = _activation_attr(activation)
        self.dtype = dtype
        self.layout = ((torch.channels_last if self.dims == 2 else torch.channels_last_3d) if channels_last
                       else torch.contiguous_format)
        weight = conv.weight.detach().to(dtype).contiguous(memory_format=self.layout)
        bias = conv.bias.detach().to(dtype) if conv.bias is not None else None
        self.weight = nn.Parameter(weight, requires_grad=False)
        self.bias = nn.Parameter(bias, requires_grad=False) if bias is not None else None
        self.use_onednn = onednn and onednn_available()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Convolve (and activate) a (B, C, H, W) or (B, C, D, H, W) input."""
        in_dtype = x.dtype
        x = x.to(self.dtype).contiguous(memory_format=self.layout)
        if self.use_onednn and x.device.type == "cpu":
            if self.transposed:
                y = torch.ops.mkldnn._convolution_transpose_pointwise(
                    x, self.weight, self.bias, self.padding, self.output_padding, self.stride, self.dilation,
                    self.groups, self.attr, self.scalars, "")
            else:
                y = torch.ops.mkldnn._convolution_pointwise(
                    x, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups,
                    self.attr, self.scalars, "")
        else:
            y = self._fallback(x)
        return y.to(in_dtype) if in_dtype.is_floating_point and in_dtype != self.dtype else y

    def _fallback(self, x: torch.Tensor) -> torch.Tensor:
        if self.transposed:
            y = F.conv_transpose3d(x, self.weight, self.bias, self.stride, self.padding, self.output_padding,
                                   self.groups, self.dilation)
        else:
            conv = F.conv2d if self.dims == 2 else F.conv3d
            y = conv(x, self.weight, self.bias, self.stride, self.padding, self.dilation, self.groups)
        if self.attr == "relu":
            return torch.relu(y)
        if self.attr == "leaky_relu":
            return F.leaky_relu(y, self.scalars[0])
        return y


def _replace_convs(model: nn.Module, channels_last: bool, dtype: torch.dtype, onednn: bool) -> None:
    """Swap every convolution for an :class:`InferenceConv`, absorbing a following activation."""
    for module in list(model.modules()):
        for name, child in list(module._modules.items()):
            if isinstance(child, _CONVS):
                module._modules[name] = InferenceConv(child, None, channels_last, dtype, onednn)
        if not isinstance(module, nn.Sequential):
            continue
        names = list(module._modules)
        # Activations directly after a conv (batch norms are Identity by now) are fused in.
        for i, name in enumerate(names):
            conv = module._modules[name]
            if not isinstance(conv, InferenceConv) or conv.attr != "none":
                continue
            j = i + 1
            while j < len(names) and isinstance(module._modules[names[j]], nn.Identity):
                j += 1
            if j < len(names) and isinstance(module._modules[names[j]], (nn.ReLU, nn.LeakyReLU)):
                conv.attr, conv.scalars = _activation_attr(module._modules[names[j]])
                module._modules[names[j]] = nn.Identity()


def optimize_for_inference(model: nn.Module, channels_last: bool = True, onednn: bool = True,
                           dtype: torch.dtype = torch.float32, patch_match_threads: int | None = 1) -> nn.Module:
    """Optimised eval-mode copy of a DeepPruner (or any conv/BN network).

    Always folds batch norms; with ``onednn`` (default) every convolution becomes an
    :class:`InferenceConv` with its activation fused, in ``channels_last`` layout if asked
    and computing in ``dtype`` (float32 or bfloat16).  The copy's ``reference_kernels`` is
    False (the efficient warping / correlation) and its PatchMatch stages run with
    ``patch_match_threads`` intra-op threads (None: the caller's setting): they are ~100
    element-wise ops on tensors of a few hundred thousand elements, where a thread barrier
    costs more than the second thread gains (27x slower with 2 threads than with 1 on the
    shared 2-core test machine).  The copy is for inference only.
    """
    if dtype not in (torch.float32, torch.bfloat16):
        raise ValueError(f"dtype must be float32 or bfloat16, got {dtype}")
    fast = fuse_batchnorm(model)
    if onednn or channels_last or dtype != torch.float32:
        _replace_convs(fast, channels_last, dtype, onednn)
    if hasattr(fast, "reference_kernels"):
        fast.reference_kernels = False
    if hasattr(fast, "patch_match_threads"):
        fast.patch_match_threads = patch_match_threads
    for p in fast.parameters():
        p.requires_grad_(False)
    return fast

