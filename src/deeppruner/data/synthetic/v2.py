"""Version 2 of the scene generator: rooms, furniture, thin structures, patterns and per-view degradations."""

from __future__ import annotations

from typing import Sequence
import math

import numpy as np

from ...errors import DeepPrunerInputError
from .config import SyntheticConfig
from .geometry import _Surface, _random_shape, _shape_radius
from .v1 import _noise_texture, _photo_texture, _resize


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
