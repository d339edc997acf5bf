"""A ``torch.utils.data.Dataset`` view of any stereo reader, for training and validation.

Per sample, in this order (each step can be switched off):

1. random crop to ``crop_size`` (default 256x512; smaller images are zero-padded at the bottom
   and right, padded pixels are invalid); ``crop_size=None`` keeps the full image;
2. ``color_jitter``: independent brightness / contrast / saturation / gamma changes on the left
   and the right image (asymmetric, as real camera pairs differ);
3. ``occlusion_patch``: with probability 0.5 a random rectangle of the *right* image is
   replaced by its mean colour, so the network sees matches without support (as in
   HSMNet / RAFT-Stereo training);
4. ImageNet normalisation (:func:`deeppruner.io.normalize_image`).

Randomness comes from torch's generator, so ``torch.manual_seed`` and DataLoader worker
seeding make runs reproducible and workers differ.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..errors import DeepPrunerInputError
from ..io import normalize_image
from .base import StereoDataset, StereoSample



def _rng() -> np.random.Generator:
    return np.random.default_rng(int(torch.randint(0, 2**62, (1,)).item()))


def _jitter(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    out = img.astype(np.float32) / 255.0
    out = out * rng.uniform(0.8, 1.2)  # brightness
    mean = out.mean()
    out = (out - mean) * rng.uniform(0.8, 1.2) + mean  # contrast
    grey = out.mean(axis=2, keepdims=True)
    out = (out - grey) * rng.uniform(0.8, 1.2) + grey  # saturation
    out = np.clip(out, 0.0, 1.0) ** rng.uniform(0.85, 1.15)  # gamma
    return np.clip(out * 255.0, 0.0, 255.0)


def _occlusion_patch(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    ph, pw = int(rng.integers(max(1, h // 16), max(2, h // 4))), \
        int(rng.integers(max(1, w // 16), max(2, w // 4)))
    y0, x0 = int(rng.integers(0, max(1, h - ph))), int(rng.integers(0, max(1, w - pw)))
    out = img.astype(np.float32, copy=True)
    out[y0:y0 + ph, x0:x0 + pw] = out.reshape(-1, 3).mean(axis=0)
    return out


class StereoTorchDataset(torch.utils.data.Dataset):
    """Wrap a stereo reader; items are dicts of tensors ``left``, ``right`` (3,H,W) float,
    ``disparity`` (H,W) float and ``valid`` (H,W) bool (plus ``noc`` when the reader has it)."""

    def __init__(self, base: StereoDataset, crop_size: tuple[int, int] | None = (256, 512),
                 augment: bool = True, color_jitter: bool = True,
                 occlusion_patch: bool = True, max_disp: float | None = None) -> None:
        if crop_size is not None and (crop_size[0] <= 0 or crop_size[1] <= 0):
            raise DeepPrunerInputError(f"crop size must be positive, got {crop_size}")
        self.base = base
        self.crop_size = crop_size
        self.color_jitter = augment and color_jitter
        self.occlusion_patch = augment and occlusion_patch
        self.max_disp = max_disp

    def __len__(self) -> int:
        return len(self.base)

    def _crop(self, rng: np.random.Generator, s: StereoSample) -> dict[str, np.ndarray]:
        arrays = {"left": s.left, "right": s.right, "disparity": s.disparity,
                  "valid": s.valid}
        if isinstance(s.extra.get("noc"), np.ndarray):
            arrays["noc"] = s.extra["noc"]
        if self.crop_size is None:
            return dict(arrays)
        ch, cw = self.crop_size
        h, w = s.disparity.shape
        y0 = int(rng.integers(0, h - ch + 1)) if h > ch else 0
        x0 = int(rng.integers(0, w - cw + 1)) if w > cw else 0
        out = {}
        for key, arr in arrays.items():
            crop = arr[y0:y0 + ch, x0:x0 + cw]
            if crop.shape[0] < ch or crop.shape[1] < cw:
                pad = [(0, ch - crop.shape[0]), (0, cw - crop.shape[1])] + \
                    [(0, 0)] * (crop.ndim - 2)
                crop = np.pad(crop, pad)  # zeros: padded pixels are invalid
            out[key] = crop
        return out

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.base[index]
        rng = _rng()
        a = self._crop(rng, sample)
        left, right = a["left"], a["right"]
        if self.color_jitter:
            left, right = _jitter(rng, left), _jitter(rng, right)
        if self.occlusion_patch and rng.random() < 0.5:
            right = _occlusion_patch(rng, right)
        valid = a["valid"] & np.isfinite(a["disparity"]) & (a["disparity"] > 0)
        if self.max_disp is not None:
            valid &= a["disparity"] < self.max_disp
        item: dict[str, Any] = {
            "left": normalize_image(left),
            "right": normalize_image(right),
            "disparity": torch.from_numpy(np.where(valid, a["disparity"], 0).astype(np.float32)),
            "valid": torch.from_numpy(np.ascontiguousarray(valid)),
            "name": sample.name,
        }
        if "noc" in a:
            item["noc"] = torch.from_numpy(np.ascontiguousarray(a["noc"] & valid))
        return item
