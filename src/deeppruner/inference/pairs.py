"""Finding stereo pairs and checking them before anything is computed.

* **Pairs** (:func:`find_pairs`): LEFT and RIGHT are two image files, two folders (pairs are
  matched by file name; a file without a partner is an error naming it) or two glob patterns
  (matched by file name the same way).
* **Sizes**: any height and width from :data:`MIN_IMAGE_SIDE` (16) px up are accepted; the
  model pads to its size multiple (at least 256) and crops back, so 100x100 works.  Smaller
  images (a 1-pixel-high strip, say) are rejected: padding them to 256 would leave almost no
  image for the network to match.  Left and right must have the same size.
"""

from __future__ import annotations

import glob
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import PathLike, image_size, read_image
from .memory import check_memory

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif",
                                   ".tiff", ".webp")
MIN_IMAGE_SIDE = 16


def _is_glob(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _match_by_name(lefts: list[Path], rights: list[Path], left_src: str,
                   right_src: str) -> list[tuple[Path, Path]]:
    right_by_name = {p.name: p for p in rights}
    left_names = {p.name for p in lefts}
    for p in lefts:
        if p.name not in right_by_name:
            raise DeepPrunerInputError(f"{p}: no right image named {p.name!r} in {right_src}")
    for p in rights:
        if p.name not in left_names:
            raise DeepPrunerInputError(f"{p}: no left image named {p.name!r} in {left_src}")
    return [(p, right_by_name[p.name]) for p in lefts]


def find_pairs(left: PathLike, right: PathLike) -> list[tuple[Path, Path]]:
    """Stereo pairs from two image files, two folders or two glob patterns.

    Folders and globs are matched by file name (``left/000001.png`` with
    ``right/000001.png``); a file without a partner raises :class:`DeepPrunerInputError`
    naming it, as do missing paths and empty folders or patterns.
    """
    left_s, right_s = str(left), str(right)
    if _is_glob(left_s) or _is_glob(right_s):
        if not (_is_glob(left_s) and _is_glob(right_s)):
            raise DeepPrunerInputError(
                f"{left_s if not _is_glob(left_s) else right_s}: LEFT and RIGHT must both be glob "
                "patterns, both folders or both files")
        lefts = sorted(Path(p) for p in glob.glob(left_s) if Path(p).is_file())
        rights = sorted(Path(p) for p in glob.glob(right_s) if Path(p).is_file())
        for pattern, found in ((left_s, lefts), (right_s, rights)):
            if not found:
                raise DeepPrunerInputError(f"{pattern}: glob pattern matches no files")
        return _match_by_name(lefts, rights, right_s, left_s)
    lp, rp = Path(left_s), Path(right_s)
    for p in (lp, rp):
        if not p.exists():
            raise DeepPrunerInputError(f"{p}: file not found")
    if lp.is_dir() != rp.is_dir():
        raise DeepPrunerInputError(
            f"{lp if lp.is_dir() else rp}: is a folder but {rp if lp.is_dir() else lp} is a file; "
            "give two files or two folders")
    if not lp.is_dir():
        return [(lp, rp)]
    lefts, rights = _images_in(lp), _images_in(rp)
    for folder, found in ((lp, lefts), (rp, rights)):
        if not found:
            raise DeepPrunerInputError(f"{folder}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return _match_by_name(lefts, rights, str(rp), str(lp))


def check_pair_headers(pairs: Sequence[tuple[PathLike, PathLike]]) -> list[tuple[int, int]]:
    """Every pair's (height, width) from the image headers, nothing decoded.

    A missing, unidentifiable or too-large image (:data:`deeppruner.io.MAX_IMAGE_PIXELS`, a
    decompression bomb) and mismatched or too-small sizes raise :class:`DeepPrunerInputError`:
    cheap enough to run before the model is loaded.
    """
    sizes = []
    for left, right in pairs:
        left_size, right_size = image_size(left), image_size(right)
        check_pair_sizes(left, right, left_size, right_size)
        sizes.append(left_size)
    return sizes


def check_pair_sizes(left: PathLike, right: PathLike, left_size: tuple[int, int] | None,
                     right_size: tuple[int, int] | None) -> None:  # None: size unknown, not checked
    """Raise if the two views differ in size or are smaller than :data:`MIN_IMAGE_SIDE`."""
    if left_size is not None and right_size is not None and left_size != right_size:
        raise DeepPrunerInputError(
            f"{left} is {left_size[1]}x{left_size[0]} but {right} is {right_size[1]}x{right_size[0]} "
            "(width x height); a stereo pair must have one size")
    for path, size in ((left, left_size), (right, right_size)):
        if size is not None and min(size) < MIN_IMAGE_SIDE:
            raise DeepPrunerInputError(
                f"{path}: image is {size[1]}x{size[0]} (width x height); both sides must be at "
                f"least {MIN_IMAGE_SIDE} px for stereo matching")


def read_pair(left: PathLike, right: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Both views as HxWx3 uint8 RGB, with size checks naming both files."""
    left_rgb, right_rgb = read_image(left), read_image(right)
    check_pair_sizes(left, right, left_rgb.shape[:2], right_rgb.shape[:2])
    return left_rgb, right_rgb


def validate_pairs(pairs: Sequence[tuple[Path, Path]], predictor: Any,
                   device: str = "cpu") -> None:
    """Check every pair's sizes and memory from headers, before anything is computed."""
    limit = predictor.max_image_size()
    for (left, _), ls in zip(pairs, check_pair_headers(pairs)):
        if limit is not None and (ls[0] > limit[0] or ls[1] > limit[1]):
            raise DeepPrunerInputError(
                f"{left}: image is {ls[1]}x{ls[0]} but the exported model takes at most "
                f"{limit[1]}x{limit[0]} (width x height); export again with a larger --height/--width")
        predictor.check_image_size(left, ls[0], ls[1])
        check_memory(left, predictor.config, ls[0], ls[1], device)
