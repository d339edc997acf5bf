"""Textures for the synthetic stereo world: natural photographs when installed, else noise."""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import numpy as np

__all__ = ["random_texture", "texture_photos"]


@functools.lru_cache(maxsize=1)
def texture_photos() -> tuple[np.ndarray, ...]:
    """Natural photographs found in installed packages, as float32 HxWx3 arrays.

    Only matplotlib's ``mpl-data/sample_data`` is searched (located without importing
    matplotlib); an empty tuple means procedural textures only.
    """
    from PIL import Image

    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        return ()
    found = []
    for location in spec.submodule_search_locations:
        folder = Path(location) / "mpl-data" / "sample_data"
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            # Logos are flat graphics, not photographs.
            if path.suffix.lower() not in (".jpg", ".jpeg", ".png") or "logo" in path.name:
                continue
            try:
                with Image.open(path) as img:
                    arr = np.asarray(img.convert("RGB"), dtype=np.float32)
            except OSError:
                continue
            if min(arr.shape[:2]) >= 64:
                found.append(arr)
    return tuple(found)


def _resize(arr: np.ndarray, h: int, w: int) -> np.ndarray:
    from PIL import Image

    chans = [np.asarray(Image.fromarray(arr[:, :, c]).resize((w, h), Image.BILINEAR))
             for c in range(arr.shape[2])]
    return np.stack(chans, axis=2)


def _noise_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w, 3), np.float32)
    base = rng.uniform(4, 32)
    weight = 1.0
    for _ in range(int(rng.integers(3, 6))):
        gh, gw = max(2, int(h / base)), max(2, int(w / base))
        grid = rng.standard_normal((gh, gw, 3)).astype(np.float32)
        out += weight * _resize(grid, h, w)
        base /= 2.0
        weight *= rng.uniform(0.5, 0.8)
    if rng.random() < 0.3:
        # Stripes add strongly oriented structure the noise lacks.
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ang, period = rng.uniform(0, np.pi), rng.uniform(6, 40)
        out += np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * 2 * np.pi / period)[..., None]
    mix = rng.uniform(-1, 1, (3, 3)).astype(np.float32) + np.eye(3, dtype=np.float32)
    out = out @ mix
    out -= out.mean(axis=(0, 1))
    out /= out.std() + 1e-6
    return out


def _photo_texture(rng: np.random.Generator, photo: np.ndarray, h: int, w: int) -> np.ndarray:
    ph, pw = photo.shape[:2]
    zoom = rng.uniform(0.4, 1.5)  # >1 magnifies the photo (smoother texture)
    ch, cw = min(ph, max(8, int(h / zoom))), min(pw, max(8, int(w / zoom)))
    y0, x0 = int(rng.integers(0, ph - ch + 1)), int(rng.integers(0, pw - cw + 1))
    crop = photo[y0:y0 + ch, x0:x0 + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    crop = crop[:, :, rng.permutation(3)]
    out = _resize(np.ascontiguousarray(crop), h, w)
    out = out - out.mean(axis=(0, 1))
    return out / (out.std() + 1e-6)


def random_texture(rng: np.random.Generator, h: int, w: int, use_photos: bool) -> np.ndarray:
    photos = texture_photos() if use_photos else ()
    if photos and rng.random() < 0.6:
        tex = _photo_texture(rng, photos[int(rng.integers(len(photos)))], h, w)
    else:
        tex = _noise_texture(rng, h, w)
    # A light [1 2 1] row filter keeps textures band-limited, so sampling them at sub-pixel
    # positions in the right view is accurate.
    tex[:, 1:-1] = 0.25 * tex[:, :-2] + 0.5 * tex[:, 1:-1] + 0.25 * tex[:, 2:]
    mean = rng.uniform(60, 190, 3).astype(np.float32)
    return np.clip(mean + rng.uniform(25, 55) * tex, 0, 255).astype(np.float32)
