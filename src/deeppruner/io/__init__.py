"""Reading and writing the file formats stereo benchmarks use.

* PFM (Portable Float Map): SceneFlow, Middlebury and ETH3D disparities.  The header is
  ``PF`` (3 channels) or ``Pf`` (1 channel), then ``width height``, then a scale whose sign
  gives the byte order (negative = little endian); rows are stored bottom-up.
* KITTI disparity PNG: 16-bit grey, disparity = value / 256, value 0 = no ground truth.
* Ordinary 8-bit images through Pillow, always returned as HxWx3 uint8 RGB.

Every writer goes through :func:`atomic_write`, so an interrupted or failed write never leaves
a partial file under the final name.  Bad input raises
:class:`~deeppruner.errors.DeepPrunerInputError` with a one-line message naming the file.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from ..errors import DeepPrunerInputError
from .files import _reason, atomic_write, check_output_dir, check_output_file, read_bytes, read_text

if TYPE_CHECKING:  # torch is imported only where a tensor is made
    import torch

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "IMAGE_SUFFIXES",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "atomic_write",
    "check_output_dir",
    "check_output_file",
    "read_bytes",
    "read_text",
    "normalize_image",
    "read_pair",
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "write_depth_png",
    "OutputRangeWarning",
    "DEPTH_PNG_SCALE",
    "read_image",
    "write_image",
    "read_disparity",
    "image_size",
    "read_raw_image",
    "MAX_IMAGE_PIXELS",
]

#: File suffixes taken as images where a folder or glob is scanned (predict, dataset readers).
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif",
                                   ".tiff", ".webp")
#: ImageNet statistics the released models were trained with (RGB in [0, 1]).
IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)

_PFM_HEADER = re.compile(rb"\A(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eEinfINFa]+)\s")


# --------------------------------------------------------------------------- PFM

def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file as float32, (H, W) for ``Pf`` or (H, W, 3) for ``PF``, top row first."""
    raw = read_bytes(path, "PFM")
    match = _PFM_HEADER.match(raw[:256])
    if match is None:
        raise DeepPrunerInputError(f"{path}: not a PFM file (bad header)")
    kind, width, height, scale_text = match.groups()
    width, height = int(width), int(height)
    try:
        scale = float(scale_text)
    except ValueError:
        raise DeepPrunerInputError(f"{path}: not a PFM file (bad scale {scale_text!r})") from None
    if width <= 0 or height <= 0:
        raise DeepPrunerInputError(f"{path}: PFM has zero size ({width}x{height})")
    if scale == 0 or not np.isfinite(scale):
        raise DeepPrunerInputError(f"{path}: PFM scale must be a non-zero number")
    channels = 3 if kind == b"PF" else 1
    count = width * height * channels
    start = match.end()
    if len(raw) - start < count * 4:
        raise DeepPrunerInputError(
            f"{path}: PFM is truncated ({len(raw) - start} data bytes, expected {count * 4})")
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    data = np.frombuffer(raw, dtype=dtype, count=count, offset=start)
    shape = (height, width, 3) if channels == 3 else (height, width)
    # PFM stores the bottom row first.
    return np.ascontiguousarray(data.reshape(shape)[::-1]).astype(np.float32, copy=False)


def _one_or_three_channels(path: PathLike, array: np.ndarray, what: str) -> np.ndarray:
    """``array`` as HxW or HxWx3 (an HxWx1 is squeezed); anything else is a one-line error."""
    arr = np.asarray(array)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or arr.size == 0:
        raise DeepPrunerInputError(
            f"{path}: cannot write {what} from an array of shape {arr.shape} (need HxW or HxWx3)")
    return arr


def write_pfm(path: PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write a float array (H, W) or (H, W, 3) as PFM; values are stored as float32."""
    arr = _one_or_three_channels(path, array, "PFM")
    kind = b"PF" if arr.ndim == 3 else b"Pf"
    height, width = arr.shape[:2]
    dtype = np.dtype("<f4" if little_endian else ">f4")
    body = np.ascontiguousarray(arr[::-1], dtype=dtype).tobytes()
    header = kind + b"\n" + f"{width} {height}\n".encode() + (b"-1.0\n" if little_endian
                                                              else b"1.0\n")
    with atomic_write(path) as tmp:
        tmp.write_bytes(header + body)


# --------------------------------------------------------------------------- KITTI PNG

#: Most pixels an image file may declare (Pillow's own decompression-bomb threshold).  Larger
#: images are refused from the header, before any pixel is decoded.
MAX_IMAGE_PIXELS = 89_478_485


def _refuse_large(path: PathLike, width: int, height: int) -> None:
    """Raise if a header declares more than :data:`MAX_IMAGE_PIXELS` pixels."""
    if width * height > MAX_IMAGE_PIXELS:
        raise DeepPrunerInputError(
            f"{path}: image is {width}x{height} ({width * height / 1e6:.1f} Mpixel), more than the "
            f"{MAX_IMAGE_PIXELS / 1e6:.1f} Mpixel limit; refused before decoding")


def _open_header(path: PathLike):  # -> PIL.Image.Image, header read, pixels not decoded
    """Open an image file and check its declared size; nothing is decoded yet."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.exists():
        raise DeepPrunerInputError(f"{path}: file not found")
    if p.is_dir():
        raise DeepPrunerInputError(f"{path}: is a folder, expected an image file")
    try:
        with warnings.catch_warnings():
            # Pillow warns (and past twice its limit raises) on huge sizes: both are refusals here.
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(p)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        found = re.search(r"\((\d+) pixels\)", str(exc))
        size = f"{int(found.group(1)) / 1e6:.1f} Mpixel" if found else "too many pixels"
        raise DeepPrunerInputError(
            f"{path}: image declares {size}, more than the {MAX_IMAGE_PIXELS / 1e6:.1f} Mpixel limit; "
            "refused before decoding") from None
    except UnidentifiedImageError:
        raise DeepPrunerInputError(
            f"{path}: not a readable image (cannot identify image file)") from None
    except Exception as exc:  # noqa: BLE001 - a corrupt header may raise anything inside Pillow
        raise DeepPrunerInputError(f"{path}: not a readable image ({_reason(exc)})") from None
    width, height = img.size
    if width <= 0 or height <= 0:
        img.close()
        raise DeepPrunerInputError(f"{path}: image has zero size ({width}x{height})")
    try:
        _refuse_large(path, width, height)
    except DeepPrunerInputError:
        img.close()
        raise
    return img


def image_size(path: PathLike) -> tuple[int, int]:
    """(height, width) of an image file from its header, without decoding pixels.

    Raises :class:`DeepPrunerInputError` for a missing, unidentifiable, zero-size or
    too-large (:data:`MAX_IMAGE_PIXELS`) image.
    """
    img = _open_header(path)
    with img:
        return img.height, img.width


def _decoded(path: PathLike, convert):  # convert: PIL.Image.Image -> np.ndarray
    """Open, check the header, decode and convert an image; any decoder failure is one line."""
    img = _open_header(path)
    with img:
        try:
            img.load()
            return convert(img)
        except DeepPrunerInputError:
            raise
        except MemoryError:
            raise DeepPrunerInputError(f"{path}: not enough memory to decode this image") from None
        except Exception as exc:  # noqa: BLE001 - Pillow reports corrupt data with many types
            raise DeepPrunerInputError(f"{path}: not a readable image ({_reason(exc)})") from None


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI 16-bit disparity PNG: (disparity float32 = value/256, valid = value > 0)."""
    def values(img) -> np.ndarray:
        if img.mode == "L":
            # An 8-bit map divided by 256 would be a disparity below 1 px everywhere.
            raise DeepPrunerInputError(
                f"{path}: 8-bit image, not a KITTI disparity map (expected a 16-bit grey PNG, value/256)")
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            raise DeepPrunerInputError(
                f"{path}: not a KITTI disparity map (expected 16-bit grey PNG, got mode {img.mode})")
        return np.asarray(img).astype(np.int64)

    raw = _decoded(path, values)
    if raw.ndim != 2 or raw.size == 0:
        raise DeepPrunerInputError(f"{path}: not a KITTI disparity map (not single-channel)")
    valid = raw > 0
    disp = (raw.astype(np.float32) / np.float32(256.0)).astype(np.float32)
    disp[~valid] = 0.0
    return disp, valid


class OutputRangeWarning(UserWarning):
    """Some values do not fit a 16-bit PNG encoding; the message says how many and what was done."""


def write_kitti_disparity(path: PathLike, disp: np.ndarray) -> None:
    """Write a disparity map as KITTI 16-bit PNG; NaN, inf and non-positive values become 0.

    Values above 65535 / 256 = 255.996 px cannot be stored: they are written as 65535 and an
    :class:`OutputRangeWarning` says how many there were (use PFM/NPY for such maps).
    """
    from PIL import Image

    d = np.asarray(disp, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise DeepPrunerInputError(f"{path}: disparity must be HxW, got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    scaled = np.round(d * 256.0)
    over = int((scaled > 65535).sum())
    if over:
        import warnings

        warnings.warn(f"{path}: {over} pixel(s) above 255.996 px clipped to 255.996 in the 16-bit "
                      "PNG; --format pfm or npy keep them", OutputRangeWarning, stacklevel=2)
    value = np.clip(scaled, 0, 65535).astype(np.uint16)
    with atomic_write(path) as tmp:
        Image.fromarray(value).save(tmp, format="PNG")


DEPTH_PNG_SCALE = 1000.0
"""Depth PNG values per unit of depth: millimetres when the baseline is in metres."""


def write_depth_png(path: PathLike, depth: np.ndarray) -> int:
    """Write depth as a 16-bit PNG of ``round(depth * 1000)`` (millimetres for metres), 0 = none.

    Depth beyond 65.535 (m) cannot be stored; such pixels are written as 0 ("no depth", never
    a wrong saturated 65.535) and an :class:`OutputRangeWarning` gives their count.  Returns
    that count.  Read back with ``value / 1000``.
    """
    from PIL import Image

    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2 or z.size == 0:
        raise DeepPrunerInputError(f"{path}: depth must be HxW, got shape {z.shape}")
    scaled = np.round(np.where(np.isfinite(z) & (z > 0), z, 0.0) * DEPTH_PNG_SCALE)
    beyond = scaled > 65535
    count = int(beyond.sum())
    if count:
        import warnings

        warnings.warn(f"{path}: {count} pixel(s) deeper than {65535 / DEPTH_PNG_SCALE:g} written as 0 "
                      "(no depth) in the 16-bit PNG; --format pfm or npy keep them",
                      OutputRangeWarning, stacklevel=2)
    value = np.where(beyond, 0, scaled).astype(np.uint16)
    with atomic_write(path) as tmp:
        Image.fromarray(value).save(tmp, format="PNG")
    return count


# --------------------------------------------------------------------------- images

def _to_rgb8(img, path: PathLike) -> np.ndarray:
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        # 16-bit grey: map 0..65535 onto 0..255 with rounding.
        v = np.asarray(img).astype(np.int64)
        v = np.clip(v, 0, 65535)
        grey = ((v * 255 + 32767) // 65535).astype(np.uint8)
        return np.repeat(grey[:, :, None], 3, axis=2)
    if mode == "F":
        raise DeepPrunerInputError(f"{path}: floating-point images are not supported")
    if mode in ("RGBA", "LA", "PA", "RGBa", "La"):
        img = img.convert("RGBA").convert("RGB")  # alpha is dropped, not composited
    elif mode != "RGB":
        # '1', 'L', 'P', 'CMYK', 'YCbCr', 'LAB', 'HSV' all have a defined conversion.
        if mode == "P" and "transparency" in img.info:
            img = img.convert("RGBA")
        img = img.convert("RGB")
    arr = np.asarray(img, dtype=np.uint8)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise DeepPrunerInputError(f"{path}: cannot convert image mode {mode} to RGB")
    return np.ascontiguousarray(arr)


def read_image(path: PathLike) -> np.ndarray:
    """Read an image file as HxWx3 uint8 RGB (grey, palette, RGBA, 16-bit are converted)."""
    return _decoded(path, lambda img: _to_rgb8(img, path))


def read_pair(left: PathLike, right: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Both views of a stereo pair as HxWx3 uint8 RGB; views of different sizes are an error."""
    a, b = read_image(left), read_image(right)
    if a.shape != b.shape:
        raise DeepPrunerInputError(
            f"{left} is {a.shape[1]}x{a.shape[0]} but {right} is {b.shape[1]}x{b.shape[0]} "
            "(width x height); a stereo pair must have one size")
    return a, b


def normalize_image(image: np.ndarray, device: Any = None) -> torch.Tensor:
    """HxWx3 RGB (uint8, or float 0..255) -> (3, H, W) float32 tensor, ImageNet-normalised.

    The one normalisation of the package: model input, training data and the ONNX backend.
    """
    import torch

    t = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).to(device).permute(2, 0, 1) / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=t.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=t.device).view(3, 1, 1)
    return (t - mean) / std


def write_image(path: PathLike, array: np.ndarray) -> None:
    """Write an HxW or HxWx3 uint8 array; the format follows the suffix (PNG if unknown)."""
    from PIL import Image

    arr = _one_or_three_channels(path, array, "image")
    if arr.dtype != np.uint8:
        raise DeepPrunerInputError(f"{path}: image array must be uint8, got {arr.dtype}")
    fmt = Image.registered_extensions().get(Path(path).suffix.lower(), "PNG")
    with atomic_write(path) as tmp:
        Image.fromarray(np.ascontiguousarray(arr)).save(tmp, format=fmt)


def read_raw_image(path: PathLike) -> np.ndarray:
    """An image's stored values as an array (any mode, no conversion), e.g. for mask files."""
    return _decoded(path, lambda img: np.asarray(img))


def read_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth disparity from a PFM or KITTI PNG file: (disparity, valid).

    Non-finite values (Middlebury/ETH3D use +inf for unknown) are invalid and set to 0.
    """
    if Path(path).suffix.lower() == ".pfm":
        disp = read_pfm(path)
        if disp.ndim == 3:
            disp = disp[:, :, 0]
        valid = np.isfinite(disp)
        disp = np.where(valid, disp, np.float32(0)).astype(np.float32)
        return disp, valid
    return read_kitti_disparity(path)
