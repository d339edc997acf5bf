"""Exporting a DeepPruner model to ONNX or TorchScript, and running the ONNX file.

The exported graph is :class:`ExportWrapper`: its inputs are

* ``left``, ``right``: ImageNet-normalised (B, 3, H, W) float32 images, H and W the fixed
  export size (a multiple of ``config.size_multiple``, at least 256);
* ``noise1``: (B, 12, H/s, W/s) PatchMatch particle offsets in [0, 1) for the first
  PatchMatch call, s = ``config.scale`` (8 for Fast, 4 for Best);
* ``noise2``: (B, 7, H/s, W/s), only for the ``*-sceneflow`` presets, whose post-CRP sampler
  is a second PatchMatch call;

and its outputs ``disparity`` and ``uncertainty`` (B, H, W).  The graph is traced with the
model's reference kernels (``model.with_execution(reference_kernels=True)``, identical values), because the
optimised ones write through ``gather(out=...)`` and size a volume from a tensor value, which
a trace cannot follow.  Passing the noise in, instead
of drawing it inside the graph, makes the exported model deterministic and lets it reproduce
the PyTorch model exactly on the same inputs (within float rounding: ~1e-5 relative measured).

The ONNX file is written with the TorchScript-based exporter (``torch.onnx.export(...,
dynamo=False)``, opset 17): it needs no ``onnxscript`` and handles the model's
data-independent Python control flow by tracing, at the fixed size.  The model's
configuration is stored in the file's metadata (``deeppruner_config``, JSON), which
:class:`OnnxPredictor` reads back.  ``onnx``/``onnxruntime`` are optional dependencies
(``pip install deeppruner[onnx]``), imported only when used.
"""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from torch import nn

from ..errors import DeepPrunerInputError
from ..io import PathLike, atomic_write, normalize_image
from ..network.execution import Executable
from .predictor import Predictor
from ..network.patchmatch import make_patch_match_noise

__all__ = ["ExportWrapper", "OnnxPredictor", "export_model", "export_onnx", "export_torchscript",
           "example_inputs", "ONNX_OPSET"]

ONNX_OPSET = 17


@contextlib.contextmanager
def _plain_kernels(model: nn.Module) -> Iterator[None]:
    """Trace with the model's reference kernels (same values as the optimised ones).

    The optimised kernels write through ``torch.gather(..., out=view)`` (lost by the ONNX
    exporter: the sparse cost volume's right-feature channels come out as uninitialised
    memory) and size PatchMatch's correlation volume with ``int(tensor.max())`` (frozen into
    a trace as a constant).  The reference kernels have neither.
    """
    if not isinstance(model, Executable):
        yield
        return
    before = model.execution
    model.with_execution(reference_kernels=True)
    try:
        yield
    finally:
        model.with_execution(before)


class ExportWrapper(nn.Module):
    """``forward(left, right, *noise) -> (disparity, uncertainty)`` around a DeepPruner."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.config = model.config

    def forward(self, left: torch.Tensor, right: torch.Tensor,
                *noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Disparity and confidence-range width for normalised images and explicit noise."""
        out = self.model(left, right, patch_match_noise=list(noise))
        return out.disparity, (out.max_disparity - out.min_disparity).abs()


def _check_size(config: Any, height: int, width: int) -> tuple[int, int]:
    if height < 1 or width < 1:
        raise DeepPrunerInputError(f"--height/--width must be positive, got {height}x{width}")
    ph, pw = config.padded_size(height, width)
    if (ph, pw) != (height, width):
        warnings.warn(f"export size {height}x{width} rounded up to the network size {ph}x{pw}",
                      stacklevel=3)
    return ph, pw


def example_inputs(config: Any, height: int, width: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Seeded (left, right, *noise) inputs of the exported graph's shapes."""
    gen = torch.Generator().manual_seed(seed + 1)
    left = torch.randn(1, 3, height, width, generator=gen)
    right = torch.randn(1, 3, height, width, generator=gen)
    return (left, right, *make_patch_match_noise(config, height, width, seed))


def _input_names(count: int) -> list[str]:
    return ["left", "right"] + [f"noise{i + 1}" for i in range(count - 2)]


def export_onnx(model: nn.Module, path: PathLike, height: int, width: int,
                opset: int = ONNX_OPSET) -> Path:
    """Export ``model`` (a DeepPruner) to an ONNX file for a fixed ``height`` x ``width``.

    Sizes are rounded up to the network size.  The file is written atomically; returns it.
    """
    try:
        import onnx
    except ImportError:
        raise DeepPrunerInputError(
            "--format onnx: needs the optional packages onnx and onnxruntime "
            "(pip install 'deeppruner[onnx]')") from None
    height, width = _check_size(model.config, height, width)
    wrapper = ExportWrapper(model.cpu().eval()).eval()
    inputs = example_inputs(model.config, height, width)
    with atomic_write(path) as tmp, torch.no_grad(), warnings.catch_warnings(), _plain_kernels(model):
        # Tracing warns about every shape check in the model; the size is fixed on purpose.
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapper, inputs, str(tmp), dynamo=False, opset_version=opset,
                          input_names=_input_names(len(inputs)),
                          output_names=["disparity", "uncertainty"], do_constant_folding=True)
        proto = onnx.load(str(tmp))
        entry = proto.metadata_props.add()
        entry.key, entry.value = "deeppruner_config", json.dumps(model.config.to_dict())
        onnx.save(proto, str(tmp))
    return Path(path)


def export_torchscript(model: nn.Module, path: PathLike, height: int, width: int) -> Path:
    """Trace ``model`` to a TorchScript file (``torch.jit.load``-able) at a fixed size."""
    height, width = _check_size(model.config, height, width)
    wrapper = ExportWrapper(model.cpu().eval()).eval()
    inputs = example_inputs(model.config, height, width)
    with atomic_write(path) as tmp, torch.no_grad(), warnings.catch_warnings(), _plain_kernels(model):
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(wrapper, inputs, check_trace=False)
        traced.save(str(tmp))
    return Path(path)


def export_model(model: nn.Module, path: PathLike, fmt: str, height: int, width: int) -> Path:
    """Export to ``fmt`` (``onnx`` or ``torchscript``); see :func:`export_onnx`."""
    if fmt == "onnx":
        return export_onnx(model, path, height, width)
    if fmt == "torchscript":
        return export_torchscript(model, path, height, width)
    raise DeepPrunerInputError(f"--format: unknown export format {fmt!r}; choose onnx or torchscript")


class OnnxPredictor(Predictor):
    """Runs an ONNX file from :func:`export_onnx` with onnxruntime, padding like ``predict``.

    The graph has the fixed export size, so it gives the PyTorch model's maps only for images
    that :meth:`deeppruner.DeepPruner.predict` pads to exactly that size (the network multiple
    at or above the image size, at least 256): padding a smaller image further changes every
    pixel's result (4.9 px mean at 256x256 in a 320x640 export).  Other sizes are refused with
    a one-line error naming the size to export (:meth:`check_image_size`).
    """

    name = "onnxruntime"

    def __init__(self, path: PathLike, device: str = "cpu") -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise DeepPrunerInputError(
                "--backend onnxruntime: needs the optional package onnxruntime "
                "(pip install 'deeppruner[onnx]')") from None
        path = Path(path)
        if not path.is_file():
            raise DeepPrunerInputError(f"{path}: ONNX file not found")
        providers = ["CPUExecutionProvider"]
        if str(device).startswith("cuda"):
            providers.insert(0, "CUDAExecutionProvider")
        try:
            self.session = ort.InferenceSession(str(path), providers=providers)
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise DeepPrunerInputError(f"{path}: not a loadable ONNX model ({first})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if "deeppruner_config" not in meta:
            raise DeepPrunerInputError(f"{path}: not exported by deeppruner export (no deeppruner_config)")
        from ..network.config import DeepPrunerConfig

        self.config = DeepPrunerConfig.from_dict(json.loads(meta["deeppruner_config"]))
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.height, self.width = (int(x) for x in self.session.get_inputs()[0].shape[-2:])
        self.weights_source = str(path)

    def max_image_size(self) -> tuple[int, int] | None:
        """The exported (height, width)."""
        return self.height, self.width

    def check_image_size(self, name: PathLike, height: int, width: int) -> None:
        """Refuse an image whose padded size is not the exported one (its maps would differ)."""
        ph, pw = self.config.padded_size(height, width)
        if (ph, pw) != (self.height, self.width):
            raise DeepPrunerInputError(
                f"{name}: image is {width}x{height}, which the model pads to {pw}x{ph}, but the ONNX "
                f"file was exported for {self.width}x{self.height} (width x height) and would give "
                f"other maps; export with --height {ph} --width {pw} or use --backend torch")

    def run(self, left: np.ndarray, right: np.ndarray,
            noise: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Run the graph on normalised (1, 3, H, W) arrays and explicit noise."""
        feeds = dict(zip(self.inputs, [left, right, *noise]))
        disparity, uncertainty = self.session.run(["disparity", "uncertainty"], feeds)
        return disparity, uncertainty

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty (float32 HxW) with the same seeded noise as the torch path."""
        h, w = left_rgb.shape[:2]
        self.check_image_size("image", h, w)
        padded = []
        for img in (left_rgb, right_rgb):
            canvas = np.zeros((1, 3, self.height, self.width), np.float32)
            canvas[0, :, self.height - h:, :w] = normalize_image(img).numpy()
            padded.append(canvas)
        noise = [n.numpy() for n in make_patch_match_noise(self.config, self.height, self.width, seed)]
        disparity, uncertainty = self.run(padded[0], padded[1], noise)
        return (np.ascontiguousarray(disparity[0, self.height - h:, :w], dtype=np.float32),
                np.ascontiguousarray(uncertainty[0, self.height - h:, :w], dtype=np.float32))
