"""Turning disparity maps into the files users' tools read.

Everything here writes through :func:`deeppruner.io.atomic_write` (directly or via the
:mod:`deeppruner.io` writers), so a failed or interrupted write never leaves a partial file.

Conventions
-----------
* **Disparity formats** (:func:`save_disparity`): ``png16`` is the KITTI encoding (uint16
  PNG, value = round(disparity * 256), 0 = invalid, saturating at 65535/256 = 255.996 px;
  read back with :func:`deeppruner.io.read_kitti_disparity`), ``pfm`` is Middlebury/SceneFlow's float32
  PFM, ``npy`` a float32 NumPy array.
* **Colour map** (:func:`colorize_disparity`): a fixed scale, 0 px -> darkest colour and
  ``max_disp`` px (192 by default, the network's search range) -> brightest; values above
  are clipped, invalid pixels (NaN, inf or <= 0) are black.  The colour table is
  :data:`COLORMAP`, 256 colours built here whose CIELAB lightness rises linearly from 12 to
  96 while the hue turns from violet through teal to yellow, so equal disparity steps look
  like equal brightness steps (no matplotlib needed).
* **Uncertainty** is the width of the confidence range the network predicts,
  ``max_disparity - min_disparity``, in pixels.  It is saved with the same writers as
  disparity (``png16`` uses the same x256 encoding) and, for viewing,
  :func:`colorize_uncertainty` maps 0 .. ``max_disp / 4`` px onto the same colour table.
* **Depth** (:func:`disparity_to_depth`): ``depth = focal * baseline / (disparity + doffs)``
  in the unit of ``baseline`` (the calibration readers return metres).  Pixels with
  ``disparity + doffs <= 0`` (or not finite) have no depth: they get ``invalid`` (0 by
  default, ``np.inf`` on request).  Saved by :func:`save_depth`: ``png16`` is
  :func:`deeppruner.io.write_depth_png`, value = round(depth x 1000) (millimetres for a
  baseline in metres), 0 = no depth; depth beyond 65.535 is written as 0 with an
  :class:`~deeppruner.io.OutputRangeWarning` (never saturated silently); ``pfm``/``npy``
  keep float32 depth.
* **Point clouds** (:func:`write_ply`): one vertex per pixel with valid depth, x right,
  y down, z forward (the camera frame of the left camera), coloured from the left image;
  binary little-endian by default, ASCII on request.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import (PathLike, atomic_write, read_text, write_depth_png, write_image, write_kitti_disparity,
                  write_pfm)

__all__ = [
    "COLORMAP",
    "DISPARITY_FORMATS",
    "Calibration",
    "apply_colormap",
    "colorize_disparity",
    "colorize_uncertainty",
    "disparity_to_depth",
    "parse_formats",
    "read_calibration",
    "read_kitti_calibration",
    "read_middlebury_calibration",
    "save_array",
    "save_depth",
    "save_disparity",
    "save_colormap",
    "write_npy",
    "write_ply",
    "depth_to_points",
]

DISPARITY_FORMATS: tuple[str, ...] = ("png16", "pfm", "npy")
_SUFFIX = {"png16": ".png", "pfm": ".pfm", "npy": ".npy"}


# --------------------------------------------------------------------------- colour map

def _lab_to_srgb(lab: np.ndarray) -> np.ndarray:
    """CIELAB (D65) to sRGB in [0, 1], clipped to the gamut."""
    L, a, b = lab[:, 0], lab[:, 1], lab[:, 2]
    fy = (L + 16.0) / 116.0
    fx = fy + a / 500.0
    fz = fy - b / 200.0
    eps = 6.0 / 29.0

    def finv(t: np.ndarray) -> np.ndarray:
        return np.where(t > eps, t ** 3, 3 * eps ** 2 * (t - 4.0 / 29.0))

    xyz = np.stack([0.95047 * finv(fx), finv(fy), 1.08883 * finv(fz)], axis=1)
    m = np.array([[3.2406, -1.5372, -0.4986],
                  [-0.9689, 1.8758, 0.0415],
                  [0.0557, -0.2040, 1.0570]])
    rgb = np.clip(xyz @ m.T, 0.0, 1.0)
    return np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * rgb ** (1 / 2.4) - 0.055)


def _build_colormap(n: int = 256) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    lightness = 12.0 + 84.0 * t
    # Chroma peaks mid-scale: very dark and very light colours cannot carry much of it.
    chroma = 30.0 + 35.0 * np.sin(np.pi * t)
    hue = np.deg2rad(300.0 - 210.0 * t)  # violet -> blue -> teal -> green -> yellow
    lab = np.stack([lightness, chroma * np.cos(hue), chroma * np.sin(hue)], axis=1)
    return np.round(_lab_to_srgb(lab) * 255.0).astype(np.uint8)


COLORMAP: np.ndarray = _build_colormap()
"""(256, 3) uint8 lookup table, darkest first (see the module docstring)."""


def apply_colormap(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """Map an HxW array onto :data:`COLORMAP` over the fixed range ``[vmin, vmax]``.

    Returns HxWx3 uint8; non-finite values are black.
    """
    v = np.asarray(values, dtype=np.float64)
    if vmax <= vmin:
        raise ValueError(f"colour range must have vmax > vmin, got [{vmin}, {vmax}]")
    finite = np.isfinite(v)
    t = np.clip((np.where(finite, v, vmin) - vmin) / (vmax - vmin), 0.0, 1.0)
    rgb = COLORMAP[np.round(t * (len(COLORMAP) - 1)).astype(np.intp)]
    rgb[~finite] = 0
    return rgb


def colorize_disparity(disparity: np.ndarray, max_disp: float = 192.0) -> np.ndarray:
    """Colour-map a disparity on the fixed scale 0 .. ``max_disp`` px; invalid (<= 0) is black."""
    d = np.asarray(disparity, dtype=np.float64)
    rgb = apply_colormap(d, 0.0, float(max_disp))
    rgb[~(np.isfinite(d) & (d > 0))] = 0
    return rgb


def colorize_uncertainty(uncertainty: np.ndarray, max_disp: float = 192.0) -> np.ndarray:
    """Colour-map a confidence-range width on the fixed scale 0 .. ``max_disp / 4`` px."""
    return apply_colormap(uncertainty, 0.0, float(max_disp) / 4.0)


def save_colormap(path: PathLike, rgb: np.ndarray) -> Path:
    """Write an HxWx3 uint8 colour image (atomically) and return its path."""
    write_image(path, rgb)
    return Path(path)


# --------------------------------------------------------------------------- arrays

def write_npy(path: PathLike, array: np.ndarray) -> None:
    """Write a NumPy ``.npy`` file atomically (never pickles objects)."""
    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(array), allow_pickle=False)


def parse_formats(text: str | Iterable[str]) -> tuple[str, ...]:
    """Parse ``"png16,pfm"`` (or a list) into a tuple of known disparity formats."""
    items = text.split(",") if isinstance(text, str) else list(text)
    formats = tuple(dict.fromkeys(s.strip().lower() for s in items if s.strip()))
    unknown = [f for f in formats if f not in DISPARITY_FORMATS]
    if unknown or not formats:
        raise DeepPrunerInputError(
            f"--format: unknown format {', '.join(unknown) or '(none)'}; "
            f"choose from {', '.join(DISPARITY_FORMATS)}")
    return formats


def save_array(path_stem: PathLike, array: np.ndarray,
               formats: Sequence[str] = DISPARITY_FORMATS) -> list[Path]:
    """Save an HxW float map as ``<path_stem>.png`` / ``.pfm`` / ``.npy`` per ``formats``.

    ``png16`` uses the KITTI x256 uint16 encoding (non-positive and non-finite values -> 0),
    ``pfm`` and ``npy`` keep float32 values exactly.  Returns the written paths.
    """
    arr = np.asarray(array, dtype=np.float32)
    stem = str(path_stem)
    written = []
    for fmt in parse_formats(formats):
        path = Path(stem + _SUFFIX[fmt])
        if fmt == "png16":
            write_kitti_disparity(path, arr)
        elif fmt == "pfm":
            write_pfm(path, arr)
        else:
            write_npy(path, arr)
        written.append(path)
    return written


def save_depth(path_stem: PathLike, depth: np.ndarray,
               formats: Sequence[str] = DISPARITY_FORMATS) -> list[Path]:
    """Save a depth map per ``formats``: ``png16`` in millimetres (see the module docstring)."""
    written = []
    for fmt in parse_formats(formats):
        if fmt == "png16":
            path = Path(str(path_stem) + _SUFFIX[fmt])
            write_depth_png(path, depth)
            written.append(path)
        else:
            written += save_array(path_stem, depth, (fmt,))
    return written


def save_disparity(path_stem: PathLike, disparity: np.ndarray,
                   formats: Sequence[str] = DISPARITY_FORMATS) -> list[Path]:
    """Save a disparity map in each of ``formats`` (``png16``, ``pfm``, ``npy``).

    ``save_disparity("out/img_disp", d)`` writes ``out/img_disp.png`` (KITTI uint16,
    disparity x 256), ``out/img_disp.pfm`` and ``out/img_disp.npy``; returns their paths.
    """
    return save_array(path_stem, disparity, formats)


# --------------------------------------------------------------------------- depth

@dataclass(frozen=True)
class Calibration:
    """What depth needs from a rectified stereo rig.

    ``focal`` and the principal point ``cx``, ``cy`` are in pixels, ``baseline`` in metres
    (readers convert), ``doffs`` is Middlebury's x-difference of the principal points (0
    elsewhere).  ``cx``/``cy`` of None mean the image centre.  ``image_size`` is the
    (height, width) the calibration was made for, when the file says (Middlebury
    ``width``/``height``, KITTI ``S_rect_02``); ``source`` names the file for messages.
    """

    focal: float
    baseline: float
    cx: float | None = None
    cy: float | None = None
    doffs: float = 0.0
    image_size: tuple[int, int] | None = None
    source: str = "calibration"

    def check_image(self, name: PathLike, height: int, width: int) -> None:
        """Refuse an image this calibration was not made for (one-line error).

        With a stored ``image_size`` the sizes must be equal.  Without one (KITTI benchmark
        ``P2``/``P3`` files) the principal point must lie inside the image: a KITTI
        calibration (cx ~ 610 of 1242) applied to a 512x256 image fails this.  The check
        cannot catch every wrong calibration, only ones for images of another size.
        """
        if self.image_size is not None:
            if tuple(self.image_size) != (height, width):
                raise DeepPrunerInputError(
                    f"{name}: image is {width}x{height} but the calibration {self.source} is for "
                    f"{self.image_size[1]}x{self.image_size[0]} (width x height)")
            return
        for label, value, size in (("cx", self.cx, width), ("cy", self.cy, height)):
            if value is not None and not 0 <= value < size:
                raise DeepPrunerInputError(
                    f"{name}: image is {width}x{height} but the calibration {self.source} has its "
                    f"principal point {label}={value:g} outside it; it was made for another image size")

    def __post_init__(self) -> None:
        if not (np.isfinite(self.focal) and self.focal > 0):
            raise DeepPrunerInputError(f"focal length must be positive, got {self.focal}")
        if not (np.isfinite(self.baseline) and self.baseline > 0):
            raise DeepPrunerInputError(f"baseline must be positive, got {self.baseline}")


def disparity_to_depth(disparity: np.ndarray, focal: float, baseline: float,
                       doffs: float = 0.0, invalid: float = 0.0) -> np.ndarray:
    """Depth ``focal * baseline / (disparity + doffs)`` in the unit of ``baseline``.

    Pixels with ``disparity + doffs <= 0`` or non-finite disparity get ``invalid``
    (0 by default; pass ``np.inf`` for "infinitely far").  Returns float32.
    """
    d = np.asarray(disparity, dtype=np.float64) + doffs
    ok = np.isfinite(d) & (d > 0)
    depth = np.full(d.shape, invalid, dtype=np.float64)
    depth[ok] = focal * baseline / d[ok]
    return depth.astype(np.float32)


def _numbers(text: str, path: PathLike, key: str) -> np.ndarray:
    try:
        return np.array([float(x) for x in re.split(r"[\s;,\[\]]+", text.strip()) if x])
    except ValueError:
        raise DeepPrunerInputError(f"{path}: calibration entry {key!r} is not numeric") from None


def read_kitti_calibration(path: PathLike) -> Calibration:
    """Focal, principal point and baseline of KITTI's colour cameras 2 and 3.

    Reads ``P_rect_02`` and ``P_rect_03`` from ``calib_cam_to_cam.txt`` (raw data) or
    ``P2``/``P3`` from the object/odometry benchmark ``calib/*.txt``.  With
    ``P = K [I | t]``: ``focal = P[0,0]``, baseline ``= (P2[0,3] - P3[0,3]) / focal`` metres.
    ``S_rect_02`` (raw data only) gives the rectified image size, kept as ``image_size``; the
    benchmark files have none, and :meth:`Calibration.check_image` then checks that the
    principal point lies inside the image.
    """
    entries: dict[str, str] = {}
    for line in read_text(path, "KITTI calibration").splitlines():
        if ":" in line:
            key, value = line.split(":", 1)
            entries[key.strip()] = value
    for left_key, right_key in (("P_rect_02", "P_rect_03"), ("P2", "P3")):
        if left_key in entries and right_key in entries:
            p2 = _numbers(entries[left_key], path, left_key)
            p3 = _numbers(entries[right_key], path, right_key)
            if p2.size != 12 or p3.size != 12:
                raise DeepPrunerInputError(f"{path}: {left_key}/{right_key} must have 12 numbers")
            p2, p3 = p2.reshape(3, 4), p3.reshape(3, 4)
            focal = float(p2[0, 0])
            if focal <= 0:
                raise DeepPrunerInputError(f"{path}: {left_key} has a non-positive focal length")
            baseline = float(p2[0, 3] - p3[0, 3]) / focal
            size = None
            if left_key == "P_rect_02" and "S_rect_02" in entries:
                s = _numbers(entries["S_rect_02"], path, "S_rect_02")
                if s.size != 2 or not (s > 0).all():
                    raise DeepPrunerInputError(f"{path}: S_rect_02 must be two positive sizes (width height)")
                size = (int(round(s[1])), int(round(s[0])))
            return Calibration(focal=focal, baseline=baseline, cx=float(p2[0, 2]),
                               cy=float(p2[1, 2]), image_size=size, source=str(path))
    raise DeepPrunerInputError(f"{path}: not a KITTI calibration (no P_rect_02/P_rect_03 or P2/P3)")


def read_middlebury_calibration(path: PathLike) -> Calibration:
    """Focal, principal point, ``doffs`` and baseline from a Middlebury ``calib.txt``.

    ``cam0=[f 0 cx; 0 f cy; 0 0 1]`` gives the focal length; ``baseline`` is in millimetres
    there and is returned in metres; ``doffs`` is required (taking it as 0 would shift every
    depth silently) and kept so depth is exact; ``width``/``height`` become ``image_size``.
    """
    entries: dict[str, str] = {}
    for line in read_text(path, "Middlebury calibration").splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            entries[key.strip()] = value
    if "cam0" not in entries or "baseline" not in entries:
        raise DeepPrunerInputError(f"{path}: not a Middlebury calibration (no cam0/baseline)")
    cam0 = _numbers(entries["cam0"], path, "cam0")
    if cam0.size != 9:
        raise DeepPrunerInputError(f"{path}: cam0 must be a 3x3 matrix")
    if "doffs" not in entries:
        # doffs shifts every depth (Middlebury 2014: often 100-300 px); 0 would be silently wrong.
        raise DeepPrunerInputError(f"{path}: Middlebury calibration without doffs (needed for depth)")
    baseline_mm = _numbers(entries["baseline"], path, "baseline")
    doffs = _numbers(entries["doffs"], path, "doffs")
    if baseline_mm.size != 1 or doffs.size != 1:
        raise DeepPrunerInputError(f"{path}: baseline and doffs must be single numbers")
    size = None
    if "width" in entries and "height" in entries:
        w, h = _numbers(entries["width"], path, "width"), _numbers(entries["height"], path, "height")
        if w.size != 1 or h.size != 1 or w[0] <= 0 or h[0] <= 0:
            raise DeepPrunerInputError(f"{path}: width and height must be positive numbers")
        size = (int(h[0]), int(w[0]))
    k = cam0.reshape(3, 3)
    return Calibration(focal=float(k[0, 0]), baseline=float(baseline_mm[0]) / 1000.0,
                       cx=float(k[0, 2]), cy=float(k[1, 2]), doffs=float(doffs[0]),
                       image_size=size, source=str(path))


def read_calibration(path: PathLike) -> Calibration:
    """Read a KITTI or Middlebury calibration file, recognised by its content."""
    text = read_text(path, "calibration")
    if re.search(r"^\s*cam0\s*=", text, flags=re.M):
        return read_middlebury_calibration(path)
    if re.search(r"^\s*(P_rect_02|P2)\s*:", text, flags=re.M):
        return read_kitti_calibration(path)
    raise DeepPrunerInputError(
        f"{path}: unknown calibration format (expected KITTI calib_cam_to_cam.txt or "
        "Middlebury calib.txt)")


# --------------------------------------------------------------------------- point cloud

def depth_to_points(depth: np.ndarray, focal: float, cx: float | None = None,
                    cy: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth map: ((N, 3) float32 points, (N,) flat pixel indices kept).

    Only pixels with finite positive depth are kept; ``cx``/``cy`` default to the centre.
    """
    z = np.asarray(depth, dtype=np.float64)
    h, w = z.shape
    cx = (w - 1) / 2.0 if cx is None else cx
    cy = (h - 1) / 2.0 if cy is None else cy
    index = np.flatnonzero(np.isfinite(z) & (z > 0))
    v, u = np.divmod(index, w)
    zz = z.reshape(-1)[index]
    points = np.stack([(u - cx) * zz / focal, (v - cy) * zz / focal, zz], axis=1)
    return points.astype(np.float32), index


def write_ply(path: PathLike, points: np.ndarray, colors: np.ndarray | None = None,
              binary: bool = True) -> Path:
    """Write a point cloud as PLY: float32 ``x y z`` and, if given, uint8 ``red green blue``.

    ``binary=True`` writes ``binary_little_endian 1.0`` (compact, read by MeshLab, Open3D,
    CloudCompare); ``binary=False`` writes ASCII.  Returns the path.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        cols = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"{len(pts)} points but {len(cols)} colours")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
              "comment written by deeppruner", f"element vertex {len(pts)}"]
    header += [f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in fields]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(head)
            if binary:
                rec = np.empty(len(pts), dtype=fields)
                rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
                if colors is not None:
                    rec["red"], rec["green"], rec["blue"] = cols[:, 0], cols[:, 1], cols[:, 2]
                f.write(rec.tobytes())
            else:
                lines = [" ".join(f"{c:.6g}" for c in p) for p in pts]
                if colors is not None:
                    lines = [f"{a} {c[0]} {c[1]} {c[2]}" for a, c in zip(lines, cols)]
                f.write(("\n".join(lines) + ("\n" if lines else "")).encode("ascii"))
    return Path(path)
