"""Predictors: what runs a model on one pair of uint8 images.

**Determinism**: PatchMatch draws random particles; :func:`TorchPredictor.predict` draws them
through :meth:`deeppruner.DeepPruner.predict`'s ``seed`` (0 by default), i.e.
:func:`deeppruner.network.patchmatch.make_patch_match_noise`, so the same pair always gives
the same disparity, the library equals the command line, and the PyTorch and ONNX backends
(:class:`deeppruner.inference.export.OnnxPredictor`) see identical noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np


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

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """Raise a one-line error if an image of this size cannot be predicted (any size here)."""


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
        """Disparity and uncertainty via ``model.predict(..., seed=seed)`` (same noise as the library)."""
        # torch.from_numpy warns on read-only arrays (Pillow gives those); copying is cheap.
        left_rgb, right_rgb = (np.array(a, copy=not a.flags.writeable) for a in (left_rgb, right_rgb))
        return self.model.predict(left_rgb, right_rgb, seed=seed)
