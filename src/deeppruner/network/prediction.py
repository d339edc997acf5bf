"""The numpy API of a stereo network, shared by DeepPruner and PSMNet: any image size in,
maps of that size out.

A network needs H and W that are multiples of ``config.size_multiple`` and at least
``config.min_size``.  :meth:`PaddedPredictor._predict_padded` zero-pads the normalised images
at the top and on the right (so pixel rows and columns keep their x coordinates, which
disparity is measured along) up to :meth:`PaddedPredictor.padded_size`, runs the network in
eval mode under ``torch.inference_mode`` and crops the maps back.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F

from ..io import normalize_image

__all__ = ["PaddedPredictor"]


class PaddedPredictor:
    """Mixin for an ``nn.Module`` with a ``config`` (``size_multiple``, ``min_size``,
    ``padded_size``): input checks, :meth:`padded_size`, :meth:`prepare` and the padded
    eval-mode run behind each network's ``predict``.

    A subclass names itself in error messages through :meth:`_network_name`.
    """

    config: Any

    def _network_name(self) -> str:
        """How the input check's message names the network."""
        return type(self).__name__

    def _check_input(self, left: torch.Tensor, right: torch.Tensor) -> None:
        cfg = self.config
        if left.dim() != 4 or left.shape[1] != 3 or left.shape != right.shape:
            raise ValueError(f"left and right must both be (B, 3, H, W) of one shape, got "
                             f"{tuple(left.shape)} and {tuple(right.shape)}")
        h, w = left.shape[-2:]
        m = cfg.size_multiple
        if h % m or w % m or h < cfg.min_size or w < cfg.min_size:
            raise ValueError(f"{self._network_name()} needs H and W that are multiples of {m} and at "
                             f"least {cfg.min_size}, got {h}x{w}; use predict() to pad any size")

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """Network input size used by ``predict`` for an image of ``height`` x ``width``."""
        return self.config.padded_size(height, width)

    def prepare(self, image: np.ndarray) -> torch.Tensor:
        """HxWx3 uint8 RGB -> ImageNet-normalised (1, 3, H, W) float tensor on the model's device."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an HxWx3 uint8 RGB image, got shape {image.shape} dtype {image.dtype}")
        return normalize_image(image, next(self.parameters()).device).unsqueeze(0)  # type: ignore[attr-defined]

    def _predict_padded(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                        run: Callable[[torch.Tensor, torch.Tensor], Any]) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty (float32 HxW) of ``run(left, right)`` on the padded pair.

        ``run`` gets the padded (1, 3, H', W') tensors and returns an output with (1, H', W')
        ``disparity`` and ``uncertainty``; it is called in eval mode under
        ``torch.inference_mode``, and the module's training flag is restored afterwards.
        """
        if left_rgb.shape != right_rgb.shape:
            raise ValueError(f"left and right images differ in size: {left_rgb.shape[:2]} vs {right_rgb.shape[:2]}")
        h, w = left_rgb.shape[:2]
        ph, pw = self.padded_size(h, w)
        module: Any = self
        was_training = module.training
        module.eval()
        try:
            with torch.inference_mode():
                # F.pad order (left, right, top, bottom): the official code pads top and right.
                left = F.pad(self.prepare(left_rgb), (0, pw - w, ph - h, 0))
                right = F.pad(self.prepare(right_rgb), (0, pw - w, ph - h, 0))
                out = run(left, right)
                disparity = out.disparity[0, ph - h:, :w]
                uncertainty = out.uncertainty[0, ph - h:, :w]
        finally:
            module.train(was_training)
        return (disparity.float().cpu().numpy().astype(np.float32),
                uncertainty.float().cpu().numpy().astype(np.float32))
