"""Inference-only rewrites of a DeepPruner model that keep its outputs (float rounding aside).

:func:`optimize_for_inference` returns an optimised copy; the original model is untouched, so
the plain network stays available for checks and timings (``deeppruner benchmark --plain``,
``--precision exact``).  The rewrites, each measured in ``benchmarks/NOTES.md``:

* :func:`fuse_batchnorm` folds every eval-mode batch norm into the convolution before it.
* :class:`InferenceConv` runs each folded convolution with its following activation fused,
  always through oneDNN on the CPU.  PyTorch's own kernel choice sends 5-D volumes whose
  ``N*C*D*H`` is below 20480 (e.g. the cost aggregation's 9-sample, 16-channel volume) to a
  slow native kernel; the heuristic was written for 4-D inputs.
* ``channels_last`` keeps feature maps and volumes in NHWC / NDHWC, the layout oneDNN computes
  in, which removes a reorder before and after every convolution.
* :class:`FactoredConv3d` convolves the sample-independent channels of a cost volume once, in
  2D, and never builds the dense volume (:class:`~deeppruner.network.costvolume.FactoredVolume`).
* :class:`SingleOutputConv3d` computes the one-channel score convolutions as a matrix product.
* :class:`FusedResidualBlock` adds the feature net's shortcuts inside the second convolution.
* PatchMatch's correlation volume is built by batched matrix products.
* ``dtype=torch.bfloat16`` runs the convolutions in bfloat16 on CPUs with AVX-512-BF16 /
  AMX, activations staying bfloat16 between them; disparities, scores, PatchMatch and
  soft-argmax stay float32 because bfloat16's 8-bit mantissa cannot hold a disparity to a
  pixel above 128.  This one changes outputs: its cost is measured as EPE against float32.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from ..network.costvolume import FactoredVolume
from ..network.execution import Executable

__all__ = ["FactoredConv3d", "Float32Outputs", "FusedResidualBlock", "InferenceConv", "SingleOutputConv3d",
           "factor_first_convs", "fuse_batchnorm", "onednn_available", "optimize_for_inference"]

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

    Inputs are converted to the module's layout (``channels_last``) and to ``dtype``.  With
    bfloat16 the output stays bfloat16, so that a stack of convolutions (and the adds, pools
    and concatenations between them) runs without a cast per layer, except for convolutions
    with a single output channel: those produce disparities or scores and return float32.
    Without oneDNN (or off the CPU) it falls back to the ordinary functional convolution,
    with the same results.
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
        self.out_channels = conv.out_channels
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
        return y.float() if self.out_channels == 1 else y

    def add(self, x: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        """``self(x) + other`` with the addition fused into the oneDNN call where possible."""
        if not (self.use_onednn and x.device.type == "cpu" and self.attr == "none" and not self.transposed):
            return self(x) + other
        x = x.to(self.dtype).contiguous(memory_format=self.layout)
        other = other.to(self.dtype).contiguous(memory_format=self.layout)
        return torch.ops.mkldnn._convolution_pointwise.binary(
            x, other, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups,
            "add", None, None, [], "")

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


class FactoredConv3d(nn.Module):
    """The first 3D convolution of a cost-volume network, computed from a :class:`FactoredVolume`.

    The channels of a concatenation volume that do not depend on the sample (left features,
    range-predictor features) are constant along the sample axis, so their 3x3x3 convolution
    equals a 2D convolution with the depth taps summed: all three taps inside the volume,
    the two inner ones at the first and the last sample (zero padding).  This module runs a
    3D convolution over the sample-dependent channels only, adds one 2D convolution of the
    constant channels (the three tap sums stacked as output channels) and then applies the
    activation.  The same results as the dense convolution up to float rounding; given a
    dense tensor it simply runs the dense convolution.
    """

    def __init__(self, conv: InferenceConv, left_planes: int, varying_planes: int) -> None:
        super().__init__()
        if conv.transposed or conv.dims != 3 or conv.groups != 1:
            raise TypeError("FactoredConv3d needs a plain 3D convolution")
        weight = conv.weight.detach().float().contiguous()
        if weight.shape[2] != 3 or conv.padding[0] != 1 or conv.stride[0] != 1 or conv.dilation[0] != 1:
            raise ValueError("FactoredConv3d needs a 3-tap, stride-1, padding-1 sample axis")
        c0, c1 = left_planes, left_planes + varying_planes
        constant = torch.cat((weight[:, :c0], weight[:, c1:]), dim=1)
        taps = torch.cat((constant.sum(2), constant[:, :, 1:].sum(2), constant[:, :, :2].sum(2)), dim=0)
        channels_last = conv.layout != torch.contiguous_format
        dense = nn.Conv3d(weight.shape[1], weight.shape[0], tuple(weight.shape[2:]), stride=tuple(conv.stride),
                          padding=tuple(conv.padding), dilation=tuple(conv.dilation), bias=conv.bias is not None)
        varying = nn.Conv3d(c1 - c0, weight.shape[0], tuple(weight.shape[2:]), stride=tuple(conv.stride),
                            padding=tuple(conv.padding), dilation=tuple(conv.dilation), bias=conv.bias is not None)
        planar = nn.Conv2d(taps.shape[1], taps.shape[0], tuple(taps.shape[2:]), stride=tuple(conv.stride[1:]),
                           padding=tuple(conv.padding[1:]), dilation=tuple(conv.dilation[1:]), bias=False)
        with torch.no_grad():
            dense.weight.copy_(weight)
            varying.weight.copy_(weight[:, c0:c1])
            planar.weight.copy_(taps)
            if conv.bias is not None:
                dense.bias.copy_(conv.bias.float())
                varying.bias.copy_(conv.bias.float())
        activation = {"relu": nn.ReLU(), "leaky_relu": nn.LeakyReLU(*conv.scalars)}.get(conv.attr)
        self.dense = InferenceConv(dense, activation, channels_last, conv.dtype, conv.use_onednn)
        self.varying = InferenceConv(varying, None, channels_last, conv.dtype, conv.use_onednn)
        self.planar = InferenceConv(planar, None, channels_last, conv.dtype, conv.use_onednn)
        self.attr, self.scalars = conv.attr, list(conv.scalars)
        self.left_planes, self.varying_planes = left_planes, varying_planes

    def forward(self, x: torch.Tensor | FactoredVolume) -> torch.Tensor:
        """Convolve a dense (B, C, S, H, W) volume or its :class:`FactoredVolume` form."""
        if not isinstance(x, FactoredVolume):
            return self.dense(x)
        if x.samples.shape[1] < 2 or x.left_planes != self.left_planes or x.left_planes + 1 != self.varying_planes:
            return self.dense(x.dense())
        out = self.varying(x.varying())
        planes = out.shape[1]
        taps = self.planar(x.constant()).to(out.dtype)
        # Tap sums: all three taps (inner samples), taps 1-2 (first sample), taps 0-1 (last).
        out[:, :, 1:-1] += taps[:, :planes].unsqueeze(2)
        out[:, :, 0] += taps[:, planes:2 * planes]
        out[:, :, -1] += taps[:, 2 * planes:]
        if self.attr == "relu":
            return out.relu_()
        if self.attr == "leaky_relu":
            return F.leaky_relu_(out, self.scalars[0])
        return out


class SingleOutputConv3d(nn.Module):
    """A stride-1 3D convolution with one output channel, as one matrix product and shifted sums.

    oneDNN computes such a layer (the score head at the end of every hourglass) at a fraction
    of its usual speed: one output channel gives its kernels nothing to vectorise over.  Here
    one GEMM projects every voxel's channels onto all kernel taps, (taps, B, S, H, W), and each
    tap's map is added to the output shifted by its offset (zero padding: shifted-out borders
    are skipped).  Computed and returned in float32 (its outputs are matching scores); the
    same results as the convolution up to rounding.
    """

    def __init__(self, conv: InferenceConv) -> None:
        super().__init__()
        weight = conv.weight.detach().float()
        if conv.transposed or conv.dims != 3 or weight.shape[0] != 1 or conv.groups != 1:
            raise TypeError("SingleOutputConv3d needs a 3D convolution with one output channel")
        kernel = tuple(weight.shape[2:])
        if list(conv.stride) != [1, 1, 1] or list(conv.dilation) != [1, 1, 1] or \
                list(conv.padding) != [k // 2 for k in kernel] or any(k % 2 == 0 for k in kernel):
            raise ValueError("SingleOutputConv3d needs an odd kernel, stride 1, dilation 1, 'same' padding")
        # (taps, C) with taps ordered (kd, kh, kw), row-major.
        self.register_buffer("taps", weight[0].permute(1, 2, 3, 0).reshape(-1, weight.shape[1]).contiguous())
        self.bias_value = float(conv.bias.detach().float().item()) if conv.bias is not None else 0.0
        self.kernel = kernel
        self.attr, self.scalars = conv.attr, list(conv.scalars)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Convolve (B, C, S, H, W) to (B, 1, S, H, W)."""
        b, c, s, h, w = x.shape
        voxels = x.float().permute(0, 2, 3, 4, 1).reshape(-1, c)
        maps = torch.mm(self.taps, voxels.t()).view(-1, b, s, h, w)
        kd, kh, kw = self.kernel
        centre = (kd // 2) * kh * kw + (kh // 2) * kw + kw // 2
        out = maps[centre].clone()
        for index in range(maps.shape[0]):
            if index == centre:
                continue
            shift = (index // (kh * kw) - kd // 2, (index // kw) % kh - kh // 2, index % kw - kw // 2)
            target, source = [slice(None)], [slice(None)]
            for delta, size in zip(shift, (s, h, w)):
                target.append(slice(max(0, -delta), size - max(0, delta)))
                source.append(slice(max(0, delta), size + min(0, delta)))
            out[tuple(target)] += maps[index][tuple(source)]
        if self.bias_value:
            out += self.bias_value
        if self.attr == "relu":
            out.relu_()
        elif self.attr == "leaky_relu":
            F.leaky_relu_(out, self.scalars[0])
        return out.unsqueeze(1)


def _replace_single_output_convs(model: nn.Module) -> None:
    for module in list(model.modules()):
        for name, child in list(module._modules.items()):
            if isinstance(child, InferenceConv) and not child.transposed and child.dims == 3 \
                    and child.weight.shape[0] == 1 and list(child.stride) == [1, 1, 1]:
                try:
                    module._modules[name] = SingleOutputConv3d(child)
                except ValueError:
                    continue


def factor_first_convs(model: nn.Module) -> int:
    """Make ``model`` feed :class:`FactoredVolume` inputs to its cost-volume networks' first convs.

    Applies to :class:`~deeppruner.network.execution.Executable` models (DeepPruner, the
    full-range baseline) whose convolutions are already :class:`InferenceConv`, and sets their
    ``execution.factored_volumes``; returns how many were replaced.
    """
    if not hasattr(model, "factored_volume_convs"):
        return 0
    count = 0
    for owner, name, left_planes, varying_planes in model.factored_volume_convs():
        conv = getattr(owner, name)
        if isinstance(conv, InferenceConv):
            setattr(owner, name, FactoredConv3d(conv, left_planes, varying_planes))
            count += 1
    if isinstance(model, Executable):
        model.with_execution(factored_volumes=count > 0)
    return count


class FusedResidualBlock(nn.Module):
    """A feature-net residual block whose shortcut addition happens inside its second convolution."""

    def __init__(self, block: nn.Module) -> None:
        super().__init__()
        self.conv1, self.downsample = block.conv1, block.downsample
        self.conv2 = next(m for m in block.conv2.modules() if isinstance(m, InferenceConv))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The block's output, ``conv2(conv1(x)) + shortcut(x)``."""
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.conv2.add(self.conv1(x), shortcut)


def _fuse_residual_adds(model: nn.Module) -> None:
    from ..network.features import ResidualBlock

    for module in list(model.modules()):
        for name, child in list(module._modules.items()):
            if isinstance(child, ResidualBlock) and isinstance(child.conv2[0], InferenceConv) \
                    and all(isinstance(m, nn.Identity) for m in list(child.conv2)[1:]):
                module._modules[name] = FusedResidualBlock(child)


class Float32Outputs(nn.Module):
    """Runs a module and casts its tensor outputs (or tuple of them) to float32."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, *args: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        """The wrapped module's outputs, in float32."""
        out = self.module(*args)
        if isinstance(out, torch.Tensor):
            return out.float()
        return tuple(t.float() for t in out)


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
                           dtype: torch.dtype = torch.float32, patch_match_threads: int | None = 1,
                           factored_volumes: bool = True) -> nn.Module:
    """Optimised eval-mode copy of a DeepPruner (or any conv/BN network).

    Always folds batch norms; with ``onednn`` (default) every convolution becomes an
    :class:`InferenceConv` with its activation fused, in ``channels_last`` layout if asked
    and computing in ``dtype`` (float32 or bfloat16).  The copy's execution options
    (:class:`~deeppruner.network.execution.ExecutionOptions`) have ``reference_kernels``
    False (the efficient warping / correlation) and its PatchMatch stages run with
    ``patch_match_threads`` intra-op threads (None: the caller's setting): they are ~100
    element-wise ops on tensors of a few hundred thousand elements, where a thread barrier
    costs more than the second thread gains (27x slower with 2 threads than with 1 on the
    shared 2-core test machine).  With ``factored_volumes`` the first 3D convolution of
    each cost-volume network reads a :class:`FactoredVolume` (:class:`FactoredConv3d`), so
    the sample-independent channels are neither repeated S times nor convolved in 3D.
    PatchMatch's correlation volume is built by matrix products (``matmul_correlation``), and
    the feature net's residual additions run inside their convolutions
    (:class:`FusedResidualBlock`).  The copy is for inference only.
    """
    if dtype not in (torch.float32, torch.bfloat16):
        raise ValueError(f"dtype must be float32 or bfloat16, got {dtype}")
    fast = fuse_batchnorm(model)
    if onednn or channels_last or dtype != torch.float32:
        _replace_convs(fast, channels_last, dtype, onednn)
        _replace_single_output_convs(fast)
        _fuse_residual_adds(fast)
        if factored_volumes:
            factor_first_convs(fast)
    if dtype != torch.float32 and isinstance(getattr(fast, "feature_extraction", None), nn.Module):
        # PatchMatch correlations and cost volumes are built from float32 features.
        fast.feature_extraction = Float32Outputs(fast.feature_extraction)
    if isinstance(fast, Executable):
        fast.with_execution(reference_kernels=False, patch_match_threads=patch_match_threads,
                            matmul_correlation=True)
    for p in fast.parameters():
        p.requires_grad_(False)
    return fast

