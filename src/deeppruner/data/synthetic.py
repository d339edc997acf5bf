"""Synthetic stereo pairs with exact disparity and occlusion ground truth.

Scene model
-----------
A scene is a slanted planar background plus a few foreground objects.  Every surface ``s`` is
described in *left-image coordinates*: a support shape (ellipse, rotated rectangle,
superellipse or a smooth blob) and a disparity function ``d_s(x, y)`` - a slanted plane, plus for
curved objects a Gaussian bump.  Textures (crops of natural photographs shipped with installed
packages, or procedural multi-octave noise) are painted on each surface in left coordinates.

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

Photometric differences (per-view, per-channel gain and bias, Gaussian noise) are applied
after rendering when ``photometric=True``.  Every pair is a pure function of ``(seed, index)``.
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
from .textures import random_texture

__all__ = ["SyntheticConfig", "generate_pair", "SyntheticStereo", "write_sceneflow_layout"]

_NEWTON_STEPS = 6


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the scene generator.

    ``max_disp`` defaults to ``min(192, width / 4)``.  ``photo_textures`` uses photographs from
    installed packages when there are any (see :func:`deeppruner.data.textures.texture_photos`).
    """

    height: int = 256
    width: int = 512
    max_disp: float | None = None
    min_objects: int = 3
    max_objects: int = 8
    curved_fraction: float = 0.5
    photo_textures: bool = True
    photometric: bool = True
    gain_range: float = 0.15
    bias_range: float = 12.0
    noise_std: float = 2.0

    def resolved_max_disp(self) -> float:
        """The maximum disparity in pixels."""
        if self.max_disp is not None:
            return float(self.max_disp)
        return float(min(192.0, self.width / 4.0))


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
    bg_texture = random_texture(rng, h, canvas_w, cfg.photo_textures)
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
        surf.texture = random_texture(rng, y_hi - y_lo + 1, x_hi - x_lo + 1, cfg.photo_textures)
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
            disp.reshape(h, w).astype(np.float32), occluded.reshape(h, w))


def _photometric(rng: np.random.Generator, img: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    gain = 1.0 + rng.uniform(-cfg.gain_range, cfg.gain_range)
    gain = gain * (1.0 + rng.uniform(-0.3, 0.3, 3) * cfg.gain_range)
    bias = rng.uniform(-cfg.bias_range, cfg.bias_range, 3)
    out = img * gain.astype(np.float32) + bias.astype(np.float32)
    if cfg.noise_std > 0:
        sigma = np.float32(rng.uniform(0, cfg.noise_std))
        out = out + sigma * rng.standard_normal(img.shape, dtype=np.float32)
    return out


def generate_pair(seed: int | Sequence[int] = 0, size: tuple[int, int] | None = None,
                  config: SyntheticConfig | None = None, name: str | None = None,
                  **overrides: object) -> StereoSample:
    """Generate one stereo pair; ``size`` is (height, width), ``overrides`` set config fields.

    The result has dense exact ``disparity`` (``valid`` all True), ``extra["occluded"]`` and
    ``extra["noc"]`` masks, and is identical for identical ``seed`` and configuration.
    """
    cfg = config or SyntheticConfig()
    if size is not None:
        cfg = replace(cfg, height=int(size[0]), width=int(size[1]))
    if overrides:
        cfg = replace(cfg, **overrides)  # type: ignore[arg-type]
    if cfg.height < 8 or cfg.width < 8:
        raise DeepPrunerInputError(
            f"synthetic: image size {cfg.width}x{cfg.height} is too small (need at least 8x8)")
    if cfg.min_objects < 0 or cfg.max_objects < cfg.min_objects:
        raise DeepPrunerInputError("synthetic: need 0 <= min_objects <= max_objects")
    rng = np.random.default_rng(seed)
    surfaces = _scene(rng, cfg)
    left, right, disp, occluded = _render(surfaces, cfg)
    if cfg.photometric:
        left, right = _photometric(rng, left, cfg), _photometric(rng, right, cfg)
    to8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    label = name if name is not None else f"synthetic-{seed}"
    return StereoSample(to8(left), to8(right), disp, np.ones(disp.shape, bool), label,
                        {"occluded": occluded, "noc": ~occluded})


class SyntheticStereo(StereoDataset):
    """``count`` generated pairs of ``size`` (height, width); pair ``i`` uses seed ``(seed, i)``."""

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
