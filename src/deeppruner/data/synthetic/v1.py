"""Version 1 of the scene generator: a slanted background and a few textured objects."""

from __future__ import annotations

import math

import numpy as np

from ...errors import DeepPrunerInputError
from ..textures import photo_set
from .config import SyntheticConfig
from .geometry import _Surface, _random_shape, _shape_radius


def texture_photos() -> tuple[np.ndarray, ...]:
    """Version 1's photographs: matplotlib's two sample photos, or ``()`` without matplotlib.

    Version 1 with ``photo_textures=True`` refuses to run without them (see
    :func:`generate_pair`); ``photo_textures=False`` reproduces what it used to generate then.
    """
    try:
        return photo_set(("matplotlib",))
    except DeepPrunerInputError:
        return ()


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


def _texture(rng: np.random.Generator, h: int, w: int, use_photos: bool) -> np.ndarray:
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


def _scene(rng: np.random.Generator, cfg: SyntheticConfig) -> list[_Surface]:
    h, w = cfg.height, cfg.width
    max_disp = cfg.resolved_max_disp()
    canvas_w = w + int(math.ceil(max_disp)) + 2

    # Background: far, gently slanted (ground-plane-like increase towards the bottom).
    bg_hi = max(1.5, 0.3 * max_disp)
    a = rng.uniform(-0.05, 0.05) * bg_hi / max(w, 1) * 4
    b = rng.uniform(0.0, 0.6) * bg_hi / max(h, 1)
    corners = [a * (x - w / 2) + b * (y - h / 2) for x in (0, canvas_w) for y in (0, h)]
    c = rng.uniform(0.5, bg_hi * 0.6) - min(corners) + 0.5
    bg_texture = _texture(rng, h, canvas_w, cfg.photo_textures)
    surfaces = [_Surface(c, a, b, w / 2, h / 2, None, None, (0, canvas_w - 1, 0, h - 1),
                         bg_texture)]
    bg_max = c + max(corners)

    n_obj = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    for _ in range(n_obj):
        shape = _random_shape(rng, w, h, canvas_w)
        radius = _shape_radius(shape)
        x_lo, x_hi = max(0, int(shape[1] - radius)), min(canvas_w - 1, int(shape[1] + radius) + 1)
        y_lo, y_hi = max(0, int(shape[2] - radius)), min(h - 1, int(shape[2] + radius) + 1)
        if x_lo >= x_hi or y_lo >= y_hi:
            continue
        lo = min(bg_max + 1.0, max_disp * 0.9)
        d0 = rng.uniform(lo, max_disp)
        bump = None
        slant = rng.uniform(0.0, 0.35)
        if rng.random() < cfg.curved_fraction:
            sx, sy = shape[3] * rng.uniform(0.5, 1.2), shape[4] * rng.uniform(0.5, 1.2)
            # |d/dx bump| <= amp/sx * exp(-1/2); keep total x-slant below 0.5.
            amp = rng.uniform(-1, 1) * (0.5 - slant) * sx / 0.61
            amp = float(np.clip(amp, -0.25 * max_disp, 0.25 * max_disp))
            bump = (amp, shape[1], shape[2], sx, sy)
        ang = rng.uniform(0, 2 * np.pi)
        a_obj, b_obj = slant * math.cos(ang), slant * math.sin(ang) * 0.8
        surf = _Surface(d0, a_obj, b_obj, shape[1], shape[2], bump, shape,
                        (x_lo, x_hi, y_lo, y_hi), np.empty((0, 0, 3), np.float32))
        # Keep the object's disparity inside (0.5, max_disp] over its box.
        gx, gy = np.meshgrid(np.linspace(x_lo, x_hi, 9), np.linspace(y_lo, y_hi, 9))
        if bump is not None:
            gx = np.concatenate([gx.ravel(), [shape[1]]])
            gy = np.concatenate([gy.ravel(), [shape[2]]])
        dv = surf.disparity(gx, gy)
        shift = min(0.0, max_disp - dv.max())
        if dv.min() + shift < 0.5:  # staying in front of the camera wins over max_disp
            shift = 0.5 - dv.min()
        surf.c += shift
        surf.texture = _texture(rng, y_hi - y_lo + 1, x_hi - x_lo + 1, cfg.photo_textures)
        surfaces.append(surf)
    return surfaces


def _photometric(rng: np.random.Generator, img: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    gain = 1.0 + rng.uniform(-cfg.gain_range, cfg.gain_range)
    gain = gain * (1.0 + rng.uniform(-0.3, 0.3, 3) * cfg.gain_range)
    bias = rng.uniform(-cfg.bias_range, cfg.bias_range, 3)
    out = img * gain.astype(np.float32) + bias.astype(np.float32)
    if cfg.noise_std > 0:
        sigma = np.float32(rng.uniform(0, cfg.noise_std))
        out = out + sigma * rng.standard_normal(img.shape, dtype=np.float32)
    return out
