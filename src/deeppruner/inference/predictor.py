"""Predictors: what runs a model on one pair of uint8 images.

**Determinism**: PatchMatch draws random particles; :func:`TorchPredictor.predict` draws them
with :func:`deeppruner.network.patchmatch.make_patch_match_noise` from a seeded generator
(seed 0 by default), so the same pair always gives the same disparity, and the PyTorch and
ONNX backends (:class:`deeppruner.inference.export.OnnxPredictor`) see identical noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..network.patchmatch import make_patch_match_noise

class Predictor:
    """What :func:`predict_pairs` needs: ``config`` and ``predict(left, right, noise_seed)``."""

    config: Any
    weights_source: str = "unknown"
    name: str = "predictor"

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(disparity, uncertainty) float32 HxW for HxWx3 uint8 images."""
        raise NotImplementedError

    def max_image_size(self) -> tuple[int, int] | None:
        """Largest (height, width) accepted, or None for any size."""
        return None


class TorchPredictor(Predictor):
    """A :class:`deeppruner.DeepPruner` with seeded PatchMatch noise."""

    name = "torch"

    def __init__(self, model: Any) -> None:
        self.model = model
        self.config = model.config
        self.weights_source = getattr(model, "weights_source", "unknown")
        self.precision: str = getattr(model, "precision", "exact")  # set by apply_precision

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty via ``model.predict`` with :func:`make_patch_match_noise`."""
        ph, pw = self.model.padded_size(*left_rgb.shape[:2])
        device = next(self.model.parameters()).device
        noise = [n.to(device) for n in make_patch_match_noise(self.config, ph, pw, seed)]
        # torch.from_numpy warns on read-only arrays (Pillow gives those); copying is cheap.
        left_rgb, right_rgb = (np.array(a, copy=not a.flags.writeable) for a in (left_rgb, right_rgb))
        return self.model.predict(left_rgb, right_rgb, patch_match_noise=noise)
