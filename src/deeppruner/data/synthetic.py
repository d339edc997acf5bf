"""Synthetic stereo pairs with exact disparity and occlusion ground truth.

Versions (``SyntheticConfig.version``)
---------------------------------------
* ``version=2`` (the default, for new training): an indoor-like room.  A back wall (fronto-
  parallel or slanted) with an optional floor and side wall meeting it along exact creases; an
  optional table (slanted top on thin legs standing on the floor) and boxes standing on the
  floor; free objects (ellipses, rectangles, superellipses, blobs; planar or curved), half of
  them placed in front of an earlier object so that occlusion boundaries also fall inside
  foreground regions; thin poles, cables and rails 1-7 px wide (``extra["thin"]``).  Textures:
  photographs (``texture_sources``, ``texture_dirs``, see :mod:`deeppruner.data.textures`),
  multi-octave noise, repeated patterns (stripes, checkerboards, grids, tiles) and, on walls,
  floors and table tops, weak smooth low-contrast paint (``extra["low_texture"]``).  The
  disparity follows indoor scenes at quarter/half resolution: at 512 px width (max_disp 128)
  about 99 % of pixels lie in 10-120 px, the wall mostly at 8-32 px, near objects up
  to 128 px.
  Every pair is a pure function of ``(seed, config)``: geometry (room, furniture, objects, thin
  structures), each surface's texture, each view's exposure and each view's degradations draw
  from separate streams ``SeedSequence(seed, spawn_key=(concern, part, ...))``, so a texture
  choice or a switched-off feature never shifts the geometry or any other feature.
* ``version=1``: the original generator - a slanted background plus ``min_objects`` to
  ``max_objects`` textured objects, one random stream for everything.  It reproduces the data
  generated before versions existed bit for bit (tested).  Its photo textures are matplotlib's
  sample photographs; when they were missing it used to fall back silently to other data
  (ground truth shifted by up to 28.8 px for seed 0), so now ``photo_textures=True`` without
  matplotlib raises a one-line :class:`DeepPrunerInputError`; ``photo_textures=False``
  reproduces what it generated without matplotlib.

The README's held-out numbers (EPE 11.63 px / D1 67.0 % for the default model, 55.18 px /
97.5 % untrained) and the shipped model's training data are **version 1**: the held-out set is
``SyntheticStereo(count=20, size=(256, 512), seed=0, version=1)`` (matplotlib installed, as in
the test environment; had it been missing, add ``photo_textures=False``), reachable as
``open_dataset("synthetic", count=20, version=1)``.  The CLI has no version flag yet: write the
set with ``write_sceneflow_layout(DIR, 20, (256, 512), seed=0, version=1)`` and run
``deeppruner evaluate --dataset synthetic --root DIR``.  The shipped demo pair is version 1 too.

Scene model
-----------
Every surface ``s`` is described in *left-image coordinates*: a support shape (ellipse,
rotated rectangle, superellipse or a smooth blob; none for the background) and a disparity
function ``d_s(x, y)`` - a slanted plane, plus for curved objects a Gaussian bump.  Textures are
painted on each surface in left coordinates.

Rendering (exact in the sense ``left(x) == right(x - d(x))``)
--------------------------------------------------------------
* Left view: a z-buffer over the surfaces covering each pixel; the largest disparity (nearest
  surface) wins.  Colours are the texture at integer positions.
* Right view: for every right pixel ``xr`` and surface ``s`` the source point is the solution
  ``x`` of ``x - d_s(x, y) = xr`` (closed form for planes; Newton iterations for curved
  surfaces, whose slant is kept below 0.5 so the mapping is monotonic and Newton converges to
  float precision).  The nearest surface whose support contains ``x`` wins and the texture is
  sampled at ``x`` (linear interpolation along the row).
* Occlusion: a left pixel with disparity ``d`` on surface ``s`` is occluded when, at its
  right-view position ``x - d``, the nearest surface is another one, or when ``x - d`` falls
  outside the right image.  The ground truth disparity is dense and exact everywhere;
  ``extra["occluded"]`` marks occluded pixels and ``extra["noc"]`` the rest.

Image-level changes after rendering
-----------------------------------
They alter the images only, never the ground truth, which stays the exact horizontal
disparity of the rendered scene.  ``photometric=True``: per-view, per-channel gain and bias and
Gaussian noise (version 2 adds per-view gamma, vignetting and signal-dependent shot noise).
Version 2 also blurs each view with its own Gaussian sigma in ``[0, blur_sigma]`` (slight
defocus) and resamples the right view at rows ``y + dy``, ``|dy| <= vertical_shift`` (a
sub-pixel vertical misalignment; ``extra["vertical_shift"]`` is ``dy``), both before the
exposure changes.  ``SyntheticConfig().clean()`` switches all of them off.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import write_image, write_pfm
from .base import StereoDataset, StereoSample
from .textures import photo_set

__all__ = ["LATEST_VERSION", "SyntheticConfig", "generate_pair", "SyntheticStereo",
           "write_sceneflow_layout", "texture_photos"]

_NEWTON_STEPS = 6


LATEST_VERSION = 2
_TEXTURE_SOURCES = ("matplotlib",)


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the scene generator (see the module docstring for the two versions).

    ``max_disp`` defaults to ``min(192, width / 4)``.  Fields marked *v2* are ignored by
    ``version=1``, which keeps its original scene model and single random stream.

    * ``photo_textures``: use photographs as textures (v1: matplotlib's; v2: ``texture_sources``
      and ``texture_dirs``); a requested source that is not installed is an error.
    * ``texture_sources`` (v2): names from :data:`deeppruner.data.textures.PHOTO_SOURCES`
      (``"matplotlib"``, ``"skimage"``); ``texture_dirs`` (v2): folders of photographs.
    * ``photo_fraction`` (v2): share of surfaces textured with a photograph when there are any.
    * ``low_texture_planes``, ``thin_structures``, ``stacked_objects``, ``repeated_patterns``
      (v2): room walls/floor/table tops with weak smooth texture; poles, wires and legs a few
      px wide; objects placed in front of other objects; stripe/tile/grid/checker textures.
    * ``photometric``: per-view gain and bias (v2 also gamma and vignetting) and sensor noise.
    * ``blur_sigma`` (v2): per-view Gaussian defocus, sigma drawn in ``[0, blur_sigma]`` px.
    * ``vertical_shift`` (v2): the right image is resampled at rows ``y + dy`` with
      ``|dy| <= vertical_shift`` px; the ground truth stays purely horizontal.
    """

    height: int = 256
    width: int = 512
    max_disp: float | None = None
    version: int = LATEST_VERSION
    min_objects: int = 3
    max_objects: int = 8
    curved_fraction: float = 0.5
    photo_textures: bool = True
    texture_sources: tuple[str, ...] = _TEXTURE_SOURCES
    texture_dirs: tuple[str, ...] = ()
    photo_fraction: float = 0.5
    low_texture_planes: bool = True
    thin_structures: bool = True
    stacked_objects: bool = True
    repeated_patterns: bool = True
    photometric: bool = True
    gain_range: float = 0.15
    bias_range: float = 12.0
    gamma_range: float = 0.15
    vignetting: float = 0.3
    noise_std: float = 2.0
    blur_sigma: float = 0.8
    vertical_shift: float = 0.5

    def __post_init__(self) -> None:
        # Folders may come as one string or a list (CLI/JSON); store a hashable tuple of str.
        for key in ("texture_sources", "texture_dirs"):
            val = getattr(self, key)
            val = (val,) if isinstance(val, (str, os.PathLike)) else val
            object.__setattr__(self, key, tuple(str(v) for v in val))

    def resolved_max_disp(self) -> float:
        """The maximum disparity in pixels."""
        if self.max_disp is not None:
            return float(self.max_disp)
        return float(min(192.0, self.width / 4.0))

    def clean(self) -> "SyntheticConfig":
        """This configuration with every appearance change off (photometric, blur, shift)."""
        return replace(self, photometric=False, blur_sigma=0.0, vertical_shift=0.0)


# --------------------------------------------------------------------------- textures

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


# --------------------------------------------------------------------------- surfaces

class _Surface:
    """A textured surface; disparity ``c + a(x-x0) + b(y-y0) + bump`` in left coordinates."""

    def __init__(self, c: float, a: float, b: float, x0: float, y0: float,
                 bump: tuple[float, float, float, float, float] | None,
                 shape: tuple | None, box: tuple[int, int, int, int],
                 texture: np.ndarray) -> None:
        self.c, self.a, self.b, self.x0, self.y0 = c, a, b, x0, y0
        self.bump = bump  # (amplitude, cx, cy, sx, sy)
        self.shape = shape
        self.box = box  # x_lo, x_hi, y_lo, y_hi inclusive, in left/canvas coordinates
        self.texture = texture  # rows y_lo..y_hi, columns x_lo..x_hi

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        d = self.c + self.a * (x - self.x0) + self.b * (y - self.y0)
        if self.bump is not None:
            amp, cx, cy, sx, sy = self.bump
            d = d + amp * np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))
        return d

    def source_x(self, xr: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Solve ``x - d(x, y) = xr`` for the left-coordinate ``x`` of this surface."""
        x = (xr + self.c - self.a * self.x0 + self.b * (y - self.y0)) / (1.0 - self.a)
        if self.bump is None:
            return x
        amp, cx, cy, sx, sy = self.bump
        gy = ((y - cy) / sy) ** 2
        for _ in range(_NEWTON_STEPS):
            u = (x - cx) / sx
            g = amp * np.exp(-0.5 * (u * u + gy))
            plane = self.c + self.a * (x - self.x0) + self.b * (y - self.y0)
            f = x - plane - g - xr
            fprime = 1.0 - self.a + g * u / sx
            x = x - f / fprime
        return x

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        if self.shape is None:
            return np.ones(np.broadcast(x, y).shape, bool)
        kind, cx, cy, rx, ry, rot, extra = self.shape
        dx, dy = x - cx, y - cy
        cs, sn = math.cos(rot), math.sin(rot)
        u, v = (cs * dx + sn * dy) / rx, (-sn * dx + cs * dy) / ry
        if kind == "ellipse":
            return u * u + v * v <= 1.0
        if kind == "rect":
            return (np.abs(u) <= 1.0) & (np.abs(v) <= 1.0)
        if kind == "superellipse":
            return np.abs(u) ** extra + np.abs(v) ** extra <= 1.0
        # blob: radius modulated by a few harmonics of the polar angle
        theta = np.arctan2(v, u)
        radius = 1.0 + sum(amp * np.cos(k * theta + ph) for k, amp, ph in extra)
        return u * u + v * v <= radius * radius

    def colour(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Texture at float column ``x`` and integer row ``y`` (linear along the row)."""
        x_lo, x_hi, y_lo, _ = self.box
        tx = np.clip(x - x_lo, 0.0, x_hi - x_lo)
        i0 = np.floor(tx).astype(np.int64)
        i1 = np.minimum(i0 + 1, x_hi - x_lo)
        f = (tx - i0).astype(np.float32)[:, None]
        rows = (y - y_lo).astype(np.int64)
        return (1.0 - f) * self.texture[rows, i0] + f * self.texture[rows, i1]


def _random_shape(rng: np.random.Generator, w: int, h: int, canvas_w: int) -> tuple:
    cx = rng.uniform(-0.05 * w, canvas_w + 0.05 * w)
    cy = rng.uniform(-0.05 * h, 1.05 * h)
    scale = min(w, h * 2)
    rx, ry = rng.uniform(0.04, 0.22) * scale, rng.uniform(0.04, 0.22) * scale
    rot = rng.uniform(0, np.pi)
    kind = ("ellipse", "rect", "superellipse", "blob")[int(rng.integers(4))]
    extra: object = None
    if kind == "superellipse":
        extra = float(rng.uniform(0.6, 4.0))
    elif kind == "blob":
        extra = tuple((k, float(rng.uniform(0, 0.35 / k ** 0.5)), float(rng.uniform(0, 6.3)))
                      for k in range(2, 6))
    return kind, cx, cy, rx, ry, rot, extra


def _shape_radius(shape: tuple) -> float:
    kind, _, _, rx, ry, _, extra = shape
    grow = 1.0
    if kind == "rect":
        grow = math.sqrt(2.0)
    elif kind == "superellipse" and extra < 2:
        grow = 2.0 ** (1.0 / extra - 0.5)  # corners of |u|^p+|v|^p<=1 stick out for p<2
    elif kind == "blob":
        grow = 1.0 + sum(a for _, a, _ in extra)
    return max(rx, ry) * grow + 1.0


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


# --------------------------------------------------------------------------- rendering

def _front(surfaces: Sequence[_Surface], xr: np.ndarray, y: np.ndarray,
           max_disp: float) -> tuple[np.ndarray, np.ndarray]:
    """For right-view positions ``(xr, y)``: index of the nearest surface and its source x."""
    bg = surfaces[0]
    best_x = bg.source_x(xr, y)
    best_d = best_x - xr
    best_id = np.zeros(xr.shape, np.int16)
    for k, s in enumerate(surfaces[1:], start=1):
        x_lo, x_hi, y_lo, y_hi = s.box
        sel = (y >= y_lo) & (y <= y_hi) & (xr >= x_lo - max_disp - 1) & (xr <= x_hi + 1)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        xs = s.source_x(xr[idx], y[idx])
        d = xs - xr[idx]
        win = s.inside(xs, y[idx]) & (d > best_d[idx]) & (xs >= x_lo) & (xs <= x_hi)
        idx, xs, d = idx[win], xs[win], d[win]
        best_x[idx], best_d[idx], best_id[idx] = xs, d, k
    return best_id, best_x


def _render(surfaces: Sequence[_Surface], cfg: SyntheticConfig):
    h, w = cfg.height, cfg.width
    max_disp = cfg.resolved_max_disp()
    yy, xx = np.mgrid[0:h, 0:w]
    xf, yf = xx.astype(np.float64).ravel(), yy.astype(np.float64).ravel()

    # Left view: z-buffer on the integer grid.
    disp = surfaces[0].disparity(xf, yf)
    owner = np.zeros(h * w, np.int16)
    for k, s in enumerate(surfaces[1:], start=1):
        x_lo, x_hi, y_lo, y_hi = s.box
        if x_lo > w - 1:
            continue
        ry, rx = np.mgrid[y_lo:y_hi + 1, x_lo:min(x_hi, w - 1) + 1]
        idx = (ry * w + rx).ravel()
        d = s.disparity(xf[idx], yf[idx])
        win = s.inside(xf[idx], yf[idx]) & (d > disp[idx])
        disp[idx[win]], owner[idx[win]] = d[win], k
    left = np.empty((h * w, 3), np.float32)
    for k, s in enumerate(surfaces):
        idx = np.flatnonzero(owner == k)
        if idx.size:
            left[idx] = s.colour(xf[idx], yf[idx])

    # Right view: nearest surface at every right pixel.
    right_owner, src_x = _front(surfaces, xf, yf, max_disp)
    right = np.empty((h * w, 3), np.float32)
    for k, s in enumerate(surfaces):
        idx = np.flatnonzero(right_owner == k)
        if idx.size:
            right[idx] = s.colour(src_x[idx], yf[idx])

    # Occlusion: is the left pixel's own surface the nearest one at its right position?
    xr = xf - disp
    in_view = (xr >= 0) & (xr <= w - 1)
    seen_owner, _ = _front(surfaces, xr, yf, max_disp)
    occluded = ~in_view | (seen_owner != owner)
    return (left.reshape(h, w, 3), right.reshape(h, w, 3),
            disp.reshape(h, w).astype(np.float32), occluded.reshape(h, w), owner.reshape(h, w))


def _photometric(rng: np.random.Generator, img: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    gain = 1.0 + rng.uniform(-cfg.gain_range, cfg.gain_range)
    gain = gain * (1.0 + rng.uniform(-0.3, 0.3, 3) * cfg.gain_range)
    bias = rng.uniform(-cfg.bias_range, cfg.bias_range, 3)
    out = img * gain.astype(np.float32) + bias.astype(np.float32)
    if cfg.noise_std > 0:
        sigma = np.float32(rng.uniform(0, cfg.noise_std))
        out = out + sigma * rng.standard_normal(img.shape, dtype=np.float32)
    return out


# --------------------------------------------------------------------------- version 2: streams

# Independent random streams, one per concern, derived from the seed with SeedSequence spawn
# keys: a texture draw can never shift the geometry (the version-1 bug), and switching one
# feature off leaves the draws of every other feature unchanged.
_GEOMETRY, _TEXTURE, _APPEARANCE, _DEGRADE = 0, 1, 2, 3
_ROOM, _FURNITURE, _OBJECTS, _THIN = 0, 1, 2, 3


def _seed_words(seed: int | Sequence[int]) -> list[int]:
    words = [int(seed)] if isinstance(seed, (int, np.integer)) else [int(v) for v in seed]
    if not words or min(words) < 0:
        raise DeepPrunerInputError(f"synthetic: seed must be non-negative integers, got {seed!r}")
    return words


def _stream(words: list[int], *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(words, spawn_key=key))


# --------------------------------------------------------------------------- version 2: textures

def _periodic_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Stripes, checkerboard, grid lines or tiles with grout: repetitive, ambiguous matches."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    # Axis-aligned patterns dominate indoors (shelves, tiles, blinds); vertical stripes are
    # the hard case for stereo, horizontal ones carry no horizontal information at all.
    ang = float(rng.choice([0.0, np.pi / 2])) if rng.random() < 0.7 else rng.uniform(0, np.pi)
    period = rng.uniform(5, 28)
    u = (xx * math.cos(ang) + yy * math.sin(ang)) / period
    v = (-xx * math.sin(ang) + yy * math.cos(ang)) / period
    kind = int(rng.integers(4))
    if kind == 0:    # stripes
        pat = np.tanh(3.0 * np.sin(2 * np.pi * u))
    elif kind == 1:  # checkerboard
        pat = np.tanh(3.0 * np.sin(2 * np.pi * u)) * np.tanh(3.0 * np.sin(2 * np.pi * v))
    else:            # grid lines (2) or tiles of slightly varying colour with grout lines (3)
        width = rng.uniform(0.06, 0.2)
        du, dv = np.abs(u - np.rint(u)), np.abs(v - np.rint(v))
        pat = -np.maximum(np.exp(-(du / width) ** 2), np.exp(-(dv / width) ** 2))
        if kind == 3:
            table = rng.uniform(-0.4, 0.4, (64, 64)).astype(np.float32)
            pat = pat + table[np.floor(u).astype(np.int64) % 64, np.floor(v).astype(np.int64) % 64]
    pat = pat[..., None] * rng.uniform(0.3, 1.0, 3).astype(np.float32)
    pat = pat + 0.15 * rng.standard_normal((h, w, 3)).astype(np.float32)  # surface grain
    pat -= pat.mean(axis=(0, 1))
    return pat / (pat.std() + 1e-6)


def _smooth_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Coarse, smooth variation only (paint, plaster): unit-std, used with a small amplitude."""
    grid = rng.standard_normal((max(2, int(h / rng.uniform(40, 120))),
                                max(2, int(w / rng.uniform(40, 120))), 3)).astype(np.float32)
    out = _resize(grid, h, w) * rng.uniform(0.3, 1.0, 3).astype(np.float32)
    # A linear shading ramp, as from a lamp on one side.
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = (xx / max(w, 1)) * rng.uniform(-1, 1) + (yy / max(h, 1)) * rng.uniform(-1, 1)
    out += 1.5 * ramp[..., None]
    out -= out.mean(axis=(0, 1))
    return out / (out.std() + 1e-6)


def _texture_v2(rng: np.random.Generator, h: int, w: int, role: str, cfg: SyntheticConfig,
                photos: tuple[np.ndarray, ...]) -> tuple[np.ndarray, bool]:
    """Texture for a surface of ``role`` ("wall", "plane", "object", "thin"); returns (rgb, low).

    ``low`` tells whether the surface got the weak smooth texture of a painted wall.
    """
    # Indoor colours are mostly muted: a grey level plus a moderate tint.
    mean = (rng.uniform(35, 220) + rng.uniform(-35, 35, 3)).astype(np.float32)
    if cfg.low_texture_planes and rng.random() < (0.7 if role == "wall" else
                                                  0.4 if role == "plane" else 0.0):
        tex = _smooth_texture(rng, h, w)
        # Walls are mostly light and unsaturated.
        grey = rng.uniform(70, 220)
        mean = (grey + rng.uniform(-15, 15, 3)).astype(np.float32)
        amp, low = rng.uniform(1.5, 5.0), True
    else:
        pick = rng.random()
        if cfg.repeated_patterns and pick < 0.2:
            tex = _periodic_texture(rng, h, w)
        elif photos and pick < 0.2 + cfg.photo_fraction:
            tex = _photo_texture(rng, photos[int(rng.integers(len(photos)))], h, w)
        else:
            tex = _noise_texture(rng, h, w)
        sat = rng.uniform(0.2, 1.0)
        tex = sat * tex + (1.0 - sat) * tex.mean(axis=2, keepdims=True)
        amp, low = rng.uniform(12, 50) if role != "thin" else rng.uniform(4, 25), False
    # Same band limit as version 1: sub-pixel sampling in the right view stays accurate.
    tex[:, 1:-1] = 0.25 * tex[:, :-2] + 0.5 * tex[:, 1:-1] + 0.25 * tex[:, 2:]
    return np.clip(mean + amp * tex, 0, 255).astype(np.float32), low


# --------------------------------------------------------------------------- version 2: scene

def _shape_box(shape: tuple, canvas_w: int, h: int) -> tuple[int, int, int, int] | None:
    """Inclusive pixel box of a support shape (tight for rectangles, so long thin ones are
    cheap), clipped to the canvas; ``None`` when nothing of it is on the canvas."""
    kind, cx, cy, rx, ry, rot = shape[:6]
    if kind == "rect":
        ex = abs(rx * math.cos(rot)) + abs(ry * math.sin(rot)) + 1.0
        ey = abs(rx * math.sin(rot)) + abs(ry * math.cos(rot)) + 1.0
    else:
        ex = ey = _shape_radius(shape)
    x_lo, x_hi = max(0, int(cx - ex)), min(canvas_w - 1, int(cx + ex) + 1)
    y_lo, y_hi = max(0, int(cy - ey)), min(h - 1, int(cy + ey) + 1)
    return (x_lo, x_hi, y_lo, y_hi) if x_lo < x_hi and y_lo < y_hi else None


def _fit(surf: _Surface, max_disp: float) -> None:
    """Shift ``surf``'s disparity into ``[0.5, max_disp]`` over its box (nearness wins)."""
    x_lo, x_hi, y_lo, y_hi = surf.box
    gx, gy = np.meshgrid(np.linspace(x_lo, x_hi, 9), np.linspace(y_lo, y_hi, 9))
    gx, gy = gx.ravel(), gy.ravel()
    if surf.bump is not None:
        gx, gy = np.append(gx, surf.bump[1]), np.append(gy, surf.bump[2])
    dv = surf.disparity(gx, gy)
    shift = min(0.0, max_disp - dv.max())
    if dv.min() + shift < 0.5:
        shift = 0.5 - dv.min()
    surf.c += shift


def _surface(c: float, a: float, b: float, x0: float, y0: float, shape: tuple | None,
             box: tuple[int, int, int, int], role: str, key: tuple[int, int],
             bump: tuple[float, float, float, float, float] | None = None) -> _Surface:
    surf = _Surface(c, a, b, x0, y0, bump, shape, box, np.empty((0, 0, 3), np.float32))
    surf.role, surf.key = role, key  # texture role and texture-stream key
    return surf


def _room(rng: np.random.Generator, cfg: SyntheticConfig, canvas_w: int) -> tuple[list, dict]:
    """Back wall, optional floor and side wall; all planes meeting along exact creases."""
    h, w, md = cfg.height, cfg.width, cfg.resolved_max_disp()
    d_wall = md * rng.uniform(0.06, 0.25)
    aw, bw = rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02)
    if rng.random() < 0.3:  # a visibly slanted wall
        aw = rng.uniform(-0.1, 0.1)
    wall = _surface(d_wall, aw, bw, w / 2, h / 2, None, (0, canvas_w - 1, 0, h - 1), "wall",
                    (_ROOM, 0))
    # Keep the whole wall in front of the camera (it is the background everywhere).
    corners = [wall.disparity(np.float64(x), np.float64(y)) for x in (0, canvas_w) for y in (0, h)]
    wall.c += max(0.0, max(1.0, 0.05 * md) - min(corners))
    out, info = [wall], {"wall": wall, "floor": None}

    yh = rng.uniform(0.45, 0.8) * h
    d_bottom = wall.disparity(np.float64(w / 2), np.float64(yh)) + md * rng.uniform(0.15, 0.45)
    has_floor = rng.random() < 0.85
    if has_floor:
        # The floor shares the wall's disparity along the horizon row (a crease, no gap).
        c_f = float(wall.disparity(np.float64(w / 2), np.float64(yh)))
        bf = (min(d_bottom, 0.9 * md) - c_f) / max(h - yh, 1.0)
        shape = ("rect", canvas_w / 2, (yh + h) / 2, canvas_w / 2 + 2, (h - yh) / 2 + 2, 0.0, None)
        floor = _surface(c_f, aw, bf, w / 2, yh, shape,
                         (0, canvas_w - 1, max(0, int(yh) - 1), h - 1), "plane", (_ROOM, 1))
        out.append(floor)
        info["floor"] = floor
    side, x_frac, slope = rng.random(), rng.uniform(0.08, 0.3), rng.uniform(0.12, 0.4)
    if side < 0.35:
        left_side = side < 0.175
        x_e = x_frac * w if left_side else (1 - x_frac) * w
        x_far = 0.0 if left_side else float(canvas_w - 1)
        d_e = float(wall.disparity(np.float64(x_e), np.float64(h / 2)))
        slope = min(slope, (0.8 * md - d_e) / max(abs(x_far - x_e), 1.0))
        a_s = aw - slope if left_side else aw + slope
        # Same disparity as the wall along x = x_e: the two walls meet in a vertical crease.
        shape = ("rect", (x_e + x_far) / 2, h / 2, abs(x_far - x_e) / 2 + 1, h / 2 + 2, 0.0, None)
        box = (0, int(x_e) + 1, 0, h - 1) if left_side else (int(x_e), canvas_w - 1, 0, h - 1)
        out.append(_surface(d_e, a_s, bw, x_e, h / 2, shape, box, "plane", (_ROOM, 2)))
    return out, info


def _floor_row(floor: _Surface | None, x: float, d: float, h: int) -> float:
    """Row where the floor reaches disparity ``d`` at column ``x`` (image bottom if never)."""
    if floor is None or floor.b <= 1e-6:
        return float(h - 1)
    y = floor.y0 + (d - floor.c - floor.a * (x - floor.x0)) / floor.b
    return float(np.clip(y, 0, h - 1))


def _furniture(rng: np.random.Generator, cfg: SyntheticConfig, canvas_w: int,
               info: dict) -> list[_Surface]:
    """A table: slanted top plane (disparity grows downwards) on thin vertical legs."""
    h, w, md = cfg.height, cfg.width, cfg.resolved_max_disp()
    present = rng.random() < 0.5
    d_wall = float(info["wall"].c)
    d_top = d_wall + (0.7 * md - d_wall) * rng.uniform(0.2, 0.8)
    half_w, half_h = rng.uniform(0.12, 0.3) * w, rng.uniform(0.04, 0.1) * h
    cx, cy = rng.uniform(0.15, 0.85) * w, rng.uniform(0.45, 0.7) * h
    b_top, a_top = rng.uniform(0.05, 0.25), rng.uniform(-0.04, 0.04)
    leg_w = rng.uniform(2.0, 6.0) * w / 512
    n_legs = int(rng.integers(2, 5))
    leg_x = np.sort(rng.uniform(-0.9, 0.9, n_legs))
    n_boxes = int(rng.integers(0, 5))
    boxes = [(rng.uniform(-0.05, 1.05) * w, rng.uniform(0.02, 0.7), rng.uniform(0.04, 0.18) * w,
              rng.uniform(0.12, 0.5) * h, rng.uniform(-0.08, 0.08)) for _ in range(n_boxes)]
    out: list[_Surface] = []
    floor = info["floor"]
    for j, (bx, depth, half_bw, tall, a_box) in enumerate(boxes, start=10):
        # A cupboard or crate standing on the floor: its front face has the floor's
        # disparity along its bottom edge, so it is grounded rather than floating.
        if floor is None:
            break
        d_lo = float(floor.disparity(np.float64(bx), np.float64(floor.y0 + 1)))
        d_hi = float(floor.disparity(np.float64(bx), np.float64(h - 1)))
        d_box = d_lo + depth * (d_hi - d_lo)
        y_bot = _floor_row(floor, bx, d_box, h)
        shape = ("rect", bx, y_bot - tall / 2, half_bw, tall / 2, 0.0, None)
        box = _shape_box(shape, canvas_w, h)
        if box is not None:
            surf = _surface(d_box, a_box, 0.0, bx, y_bot, shape, box, "object", (_FURNITURE, j))
            _fit(surf, md)
            out.append(surf)
    if not present:
        return out
    shape = ("rect", cx, cy, half_w, half_h, 0.0, None)
    box = _shape_box(shape, canvas_w, h)
    if box is None:
        return out
    top = _surface(d_top, a_top, b_top, cx, cy, shape, box, "plane", (_FURNITURE, 0))
    _fit(top, md)
    out.append(top)
    if cfg.thin_structures:
        for j, fx in enumerate(leg_x, start=1):
            x = cx + fx * half_w
            d_leg = float(top.disparity(np.float64(x), np.float64(cy + half_h)))
            y0, y1 = cy + half_h, _floor_row(info["floor"], x, d_leg, h)
            if y1 - y0 < 3:
                continue
            leg_shape = ("rect", x, (y0 + y1) / 2, leg_w / 2, (y1 - y0) / 2, 0.0, None)
            leg_box = _shape_box(leg_shape, canvas_w, h)
            if leg_box is not None:
                out.append(_surface(d_leg, 0.0, 0.0, x, y0, leg_shape, leg_box, "thin",
                                    (_FURNITURE, j)))
    return out


def _objects(rng: np.random.Generator, cfg: SyntheticConfig, canvas_w: int,
             info: dict) -> list[_Surface]:
    """Boxes, discs and blobs at indoor depths, some placed in front of earlier ones."""
    h, w, md = cfg.height, cfg.width, cfg.resolved_max_disp()
    d_wall = float(info["wall"].c)
    out: list[_Surface] = []
    for j in range(int(rng.integers(cfg.min_objects, cfg.max_objects + 1))):
        # Centres within the left image (v1 spread them over the whole canvas, which wastes
        # many objects on the strip only the right camera sees).
        shape = _random_shape(rng, w, h, w)
        near = rng.random() < 0.15
        d0 = rng.uniform(0.75, 1.0) * md if near else rng.uniform(d_wall + 3, 0.75 * md)
        stack, off, gap = rng.random() < 0.5, rng.uniform(-0.8, 0.8, 2), rng.uniform(4, 25)
        slant, ang = rng.uniform(0.0, 0.35), rng.uniform(0, 2 * np.pi)
        curved = rng.random() < cfg.curved_fraction
        bump_s, bump_a = rng.uniform(0.5, 1.2, 2), rng.uniform(-1, 1)
        if cfg.stacked_objects and stack and out:
            # In front of the previous object and overlapping it: occlusion boundaries inside
            # a foreground region, not only against the wall.
            prev = out[-1]
            kind, pcx, pcy, prx, pry = prev.shape[:5]
            shape = (shape[0], pcx + off[0] * prx, pcy + off[1] * pry,
                     shape[3] * 0.7, shape[4] * 0.7) + tuple(shape[5:])
            d0 = float(prev.disparity(np.float64(shape[1]), np.float64(shape[2]))) + gap * md / 128
        box = _shape_box(shape, canvas_w, h)
        if box is None:
            continue
        bump = None
        if curved:
            sx, sy = shape[3] * bump_s[0], shape[4] * bump_s[1]
            amp = float(np.clip(bump_a * (0.5 - slant) * sx / 0.61, -0.25 * md, 0.25 * md))
            bump = (amp, shape[1], shape[2], sx, sy)
        surf = _surface(d0, slant * math.cos(ang), slant * math.sin(ang) * 0.8, shape[1],
                        shape[2], shape, box, "object", (_OBJECTS, j), bump)
        _fit(surf, md)
        out.append(surf)
    return out


def _thin(rng: np.random.Generator, cfg: SyntheticConfig, canvas_w: int,
          info: dict) -> list[_Surface]:
    """Poles, cables and rails a few pixels wide, at any depth in front of the wall."""
    h, w, md = cfg.height, cfg.width, cfg.resolved_max_disp()
    d_wall = float(info["wall"].c)
    px = w / 512  # widths are given for 512-wide images
    out: list[_Surface] = []
    for j in range(int(rng.integers(1, 6))):
        kind = int(rng.integers(3))
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        # (rotation of the long axis, length, width): widths are for 512-px-wide images.
        if kind == 0:    # pole: near-vertical, 2-7 px
            rot = np.pi / 2 + rng.uniform(-0.08, 0.08)
            length, width = rng.uniform(0.4, 1.2) * h, rng.uniform(2, 7) * px
        elif kind == 1:  # cable: any direction, 1.2-3 px
            rot = rng.uniform(0, np.pi)
            length, width = rng.uniform(0.3, 1.0) * w, rng.uniform(1.2, 3) * px
        else:            # rail / shelf edge: near-horizontal, 2-5 px
            rot = rng.uniform(-0.1, 0.1)
            length, width = rng.uniform(0.2, 0.8) * w, rng.uniform(2, 5) * px
        d0 = rng.uniform(d_wall + 2, md)
        along = rng.uniform(-0.15, 0.15)  # depth change along the structure
        shape = ("rect", cx, cy, length / 2, width / 2, float(rot), None)
        box = _shape_box(shape, canvas_w, h)
        if box is None:
            continue
        surf = _surface(d0, along * math.cos(rot), along * math.sin(rot), cx, cy, shape, box,
                        "thin", (_THIN, j))
        _fit(surf, md)
        out.append(surf)
    return out


def _scene_v2(words: list[int], cfg: SyntheticConfig,
              photos: tuple[np.ndarray, ...]) -> list[_Surface]:
    """All surfaces of a version-2 scene, background first, textured from their own streams."""
    md = cfg.resolved_max_disp()
    canvas_w = cfg.width + int(math.ceil(md)) + 2
    surfaces, info = _room(_stream(words, _GEOMETRY, _ROOM), cfg, canvas_w)
    surfaces += _furniture(_stream(words, _GEOMETRY, _FURNITURE), cfg, canvas_w, info)
    surfaces += _objects(_stream(words, _GEOMETRY, _OBJECTS), cfg, canvas_w, info)
    if cfg.thin_structures:
        surfaces += _thin(_stream(words, _GEOMETRY, _THIN), cfg, canvas_w, info)
    for surf in surfaces:
        x_lo, x_hi, y_lo, y_hi = surf.box
        surf.texture, surf.low = _texture_v2(_stream(words, _TEXTURE, *surf.key),
                                             y_hi - y_lo + 1, x_hi - x_lo + 1, surf.role, cfg,
                                             photos)
    return surfaces


# --------------------------------------------------------------------------- version 2: images

def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (edge-replicating), a slight per-view defocus."""
    if sigma < 0.05:
        return img
    r = int(math.ceil(2.5 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2).astype(np.float32)
    k /= k.sum()
    h, w = img.shape[:2]
    pad = np.pad(img, ((0, 0), (r, r), (0, 0)), mode="edge")
    rows = sum(k[i] * pad[:, i:i + w] for i in range(2 * r + 1))
    pad = np.pad(rows, ((r, r), (0, 0), (0, 0)), mode="edge")
    return sum(k[i] * pad[i:i + h] for i in range(2 * r + 1)).astype(np.float32)


def _shift_rows(img: np.ndarray, dy: float) -> np.ndarray:
    """Resample ``img`` at rows ``y + dy`` (linear, edge-clamped): a vertical misalignment."""
    h = img.shape[0]
    y = np.arange(h, dtype=np.float64) + dy
    y0 = np.floor(y).astype(np.int64)
    f = (y - y0).astype(np.float32)[:, None, None]
    return ((1 - f) * img[np.clip(y0, 0, h - 1)] + f * img[np.clip(y0 + 1, 0, h - 1)]
            ).astype(np.float32)


def _appearance(rng: np.random.Generator, img: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    """Per-view exposure: gamma, vignetting, gain and bias, then read and shot noise."""
    h, w = img.shape[:2]
    gamma = math.exp(rng.uniform(-cfg.gamma_range, cfg.gamma_range))
    # Gamma through a 1/4-grey-level lookup table: a full-image float power costs more than the
    # rest of this function, and the table's error (< 0.1 grey level) is far below the noise.
    lut = (255.0 * (np.arange(1021, dtype=np.float32) / 1020.0) ** gamma).astype(np.float32)
    out = lut[np.rint(np.clip(img, 0, 255) * 4.0).astype(np.int32)]
    v = rng.uniform(0, cfg.vignetting)
    cx, cy = w / 2 * (1 + rng.uniform(-0.2, 0.2)), h / 2 * (1 + rng.uniform(-0.2, 0.2))
    rx = ((np.arange(w, dtype=np.float32) - cx) / (w / 2)) ** 2
    ry = ((np.arange(h, dtype=np.float32) - cy) / (w / 2)) ** 2  # round, sized by the width
    vig = 1.0 - v * np.minimum(ry[:, None] + rx[None, :], 2.0) / 2.0
    gain = (1.0 + rng.uniform(-cfg.gain_range, cfg.gain_range)) \
        * (1.0 + rng.uniform(-0.3, 0.3, 3) * cfg.gain_range)
    bias = rng.uniform(-cfg.bias_range, cfg.bias_range, 3).astype(np.float32)
    out *= vig[..., None]
    out *= gain.astype(np.float32)
    out += bias
    if cfg.noise_std > 0:
        sigma, shot = rng.uniform(0, cfg.noise_std), rng.uniform(0, 0.05 * cfg.noise_std)
        std = np.maximum(out, 0.0)
        std *= np.float32(shot)
        std += np.float32(sigma * sigma)
        np.sqrt(std, out=std)
        std *= rng.standard_normal(img.shape, dtype=np.float32)
        out += std
    return out


# --------------------------------------------------------------------------- public API

def _resolve(size: tuple[int, int] | None, config: SyntheticConfig | None,
             overrides: dict) -> SyntheticConfig:
    cfg = config or SyntheticConfig()
    if size is not None:
        cfg = replace(cfg, height=int(size[0]), width=int(size[1]))
    if overrides:
        unknown = set(overrides) - set(SyntheticConfig.__dataclass_fields__)
        if unknown:
            raise DeepPrunerInputError(f"synthetic: unknown option(s) {', '.join(sorted(unknown))}")
        cfg = replace(cfg, **overrides)  # type: ignore[arg-type]
    if cfg.version not in (1, 2):
        raise DeepPrunerInputError(f"synthetic: version must be 1 or 2, got {cfg.version!r}")
    if cfg.height < 8 or cfg.width < 8:
        raise DeepPrunerInputError(
            f"synthetic: image size {cfg.width}x{cfg.height} is too small (need at least 8x8)")
    if cfg.min_objects < 0 or cfg.max_objects < cfg.min_objects:
        raise DeepPrunerInputError("synthetic: need 0 <= min_objects <= max_objects")
    return cfg


def generate_pair(seed: int | Sequence[int] = 0, size: tuple[int, int] | None = None,
                  config: SyntheticConfig | None = None, name: str | None = None,
                  **overrides: object) -> StereoSample:
    """Generate one stereo pair; ``size`` is (height, width), ``overrides`` set config fields.

    The result has dense exact ``disparity`` (``valid`` all True), ``extra["occluded"]`` and
    ``extra["noc"]`` masks (version 2 adds ``"thin"`` and ``"low_texture"`` masks and the
    applied ``"vertical_shift"`` in px) and is a pure function of ``seed`` and the config.
    Photo textures that are asked for but not installed raise :class:`DeepPrunerInputError`.
    """
    cfg = _resolve(size, config, overrides)
    to8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    label = name if name is not None else f"synthetic-{seed}"
    if cfg.version == 1:
        if cfg.photo_textures:
            photo_set(("matplotlib",))  # raises a one-line "install matplotlib" error
        # Version 1 keeps its single stream, so it reproduces earlier data bit for bit.
        rng = np.random.default_rng(seed)
        surfaces = _scene(rng, cfg)
        left, right, disp, occluded, _ = _render(surfaces, cfg)
        if cfg.photometric:
            left, right = _photometric(rng, left, cfg), _photometric(rng, right, cfg)
        return StereoSample(to8(left), to8(right), disp, np.ones(disp.shape, bool), label,
                            {"occluded": occluded, "noc": ~occluded})

    words = _seed_words(seed)
    photos = photo_set(cfg.texture_sources, cfg.texture_dirs) if cfg.photo_textures else ()
    surfaces = _scene_v2(words, cfg, photos)
    left, right, disp, occluded, owner = _render(surfaces, cfg)
    # Image-level degradations after the exact rendering; the ground truth is not changed.
    deg_l, deg_r = _stream(words, _DEGRADE, 0), _stream(words, _DEGRADE, 1)
    left = _blur(left, deg_l.uniform(0, cfg.blur_sigma)) if cfg.blur_sigma > 0 else left
    right = _blur(right, deg_r.uniform(0, cfg.blur_sigma)) if cfg.blur_sigma > 0 else right
    dy = float(deg_r.uniform(-cfg.vertical_shift, cfg.vertical_shift)) \
        if cfg.vertical_shift > 0 else 0.0
    if dy:
        right = _shift_rows(right, dy)
    if cfg.photometric:
        left = _appearance(_stream(words, _APPEARANCE, 0), left, cfg)
        right = _appearance(_stream(words, _APPEARANCE, 1), right, cfg)
    thin = np.array([s.role == "thin" for s in surfaces])[owner]
    low = np.array([bool(s.low) for s in surfaces])[owner]
    return StereoSample(to8(left), to8(right), disp, np.ones(disp.shape, bool), label,
                        {"occluded": occluded, "noc": ~occluded, "thin": thin,
                         "low_texture": low, "vertical_shift": dy})


class SyntheticStereo(StereoDataset):
    """``count`` generated pairs of ``size`` (height, width); pair ``i`` uses seed ``(seed, i)``.

    ``overrides`` set :class:`SyntheticConfig` fields, e.g. ``version=1`` for the held-out set
    behind the README's numbers or ``texture_dirs=("/usr/share/backgrounds",)``.
    """

    name = "synthetic"

    def __init__(self, count: int = 100, size: tuple[int, int] = (256, 512), seed: int = 0,
                 config: SyntheticConfig | None = None, **overrides: object) -> None:
        super().__init__()
        if count < 0:
            raise DeepPrunerInputError(f"synthetic: count must be >= 0, got {count}")
        cfg = replace(config or SyntheticConfig(), height=int(size[0]), width=int(size[1]))
        self.config = replace(cfg, **overrides) if overrides else cfg  # type: ignore[arg-type]
        self.seed = int(seed)
        self.items = list(range(int(count)))

    def load(self, index: int) -> StereoSample:
        """Generate pair ``index``."""
        return generate_pair((self.seed, index), config=self.config,
                             name=f"synthetic-{self.seed}-{index:06d}")


def write_sceneflow_layout(root: str | os.PathLike[str], count: int,
                           size: tuple[int, int] = (256, 512), seed: int = 0,
                           part: str = "TRAIN", **overrides: object) -> Path:
    """Write ``count`` generated pairs under ``root`` in the FlyingThings3D layout.

    Files: ``frames_cleanpass/<part>/A/<seq>/{left,right}/<frame>.png``,
    ``disparity/<part>/A/<seq>/left/<frame>.pfm`` and the occlusion mask
    ``disparity_occlusions/<part>/A/<seq>/left/<frame>.png`` (255 = occluded); ten frames per
    sequence.  :class:`~deeppruner.data.sceneflow.SceneFlow` reads the folder back.
    """
    part = part.upper()
    if part not in ("TRAIN", "TEST"):
        raise DeepPrunerInputError(f"synthetic: part must be TRAIN or TEST, got {part!r}")
    base = Path(root)
    data = SyntheticStereo(count, size, seed, **overrides)
    for i in range(len(data)):
        sample = data[i]
        rel = Path(part) / "A" / f"{i // 10:04d}"
        frame = f"{i % 10:04d}"
        for folder in ("frames_cleanpass/" + str(rel / "left"),
                       "frames_cleanpass/" + str(rel / "right"),
                       "disparity/" + str(rel / "left"),
                       "disparity_occlusions/" + str(rel / "left")):
            (base / folder).mkdir(parents=True, exist_ok=True)
        write_image(base / "frames_cleanpass" / rel / "left" / f"{frame}.png", sample.left)
        write_image(base / "frames_cleanpass" / rel / "right" / f"{frame}.png", sample.right)
        write_pfm(base / "disparity" / rel / "left" / f"{frame}.pfm", sample.disparity)
        write_image(base / "disparity_occlusions" / rel / "left" / f"{frame}.png",
                    sample.extra["occluded"].astype(np.uint8) * 255)
    return base
