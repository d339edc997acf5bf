"""Surfaces in left-image coordinates and the exact two-view renderer (z-buffer, occlusion)."""

from __future__ import annotations

from typing import Sequence
import math

import numpy as np

from .config import SyntheticConfig


_NEWTON_STEPS = 6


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
        """This surface's disparity at left-image coordinates ``(x, y)`` (plane plus bump)."""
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
        """Whether each ``(x, y)`` lies inside this surface's outline (everywhere if it has none)."""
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
