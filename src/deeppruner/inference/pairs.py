"""Finding stereo pairs and checking them before anything is computed.

* **Pairs** (:func:`find_pairs`): LEFT and RIGHT are two image files, two folders (pairs are
  matched by file name; a file without a partner is an error naming it) or two glob patterns
  (matched by the text their wildcards matched, see :func:`glob_key`).
* **Sizes**: any height and width from :data:`MIN_IMAGE_SIDE` (16) px up are accepted; the
  model pads to its size multiple (at least 256) and crops back, so 100x100 works.  Smaller
  images (a 1-pixel-high strip, say) are rejected: padding them to 256 would leave almost no
  image for the network to match.  Left and right must have the same size.
"""

from __future__ import annotations

import glob
import re
from pathlib import Path
from typing import Any, Callable, Sequence

from ..errors import DeepPrunerInputError
from ..io import IMAGE_SUFFIXES, PathLike, image_size, read_image, read_pair
from .memory import check_predictor_memory

__all__ = ["find_pairs", "glob_key", "check_pair_sizes", "read_pair", "validate_pairs", "MIN_IMAGE_SIDE"]

MIN_IMAGE_SIDE = 16


def _is_glob(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def _is_image(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES and not path.name.startswith(".")


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if _is_image(p))


def _glob_regex(pattern: str) -> re.Pattern[str]:
    """``pattern`` as a regular expression with one group per wildcard (``*``, ``?``, ``[...]``)."""
    out, i = [], 0
    while i < len(pattern):
        ch = pattern[i]
        if ch == "*":
            while i + 1 < len(pattern) and pattern[i + 1] == "*":
                i += 1
            out.append("([^/]*)")
        elif ch == "?":
            out.append("([^/])")
        elif ch == "[" and pattern.find("]", i + (3 if pattern[i + 1:i + 2] == "!" else 2)) > 0:
            close = pattern.find("]", i + (3 if pattern[i + 1:i + 2] == "!" else 2))
            body = pattern[i + 1:close].replace("\\", "\\\\")
            body = "^" + body[1:] if body.startswith("!") else body.replace("^", "\\^")
            out.append(f"([{body}])")
            i = close
        else:
            out.append(re.escape(ch))
        i += 1
    return re.compile("".join(out) + r"\Z")


def glob_key(pattern: str, path: PathLike) -> tuple[str, ...]:
    """The texts ``pattern``'s wildcards matched in ``path`` (what pairs a left with a right).

    ``glob_key("L/*_left.png", "L/0001_left.png") == ("0001",)``, so ``L/*_left.png`` pairs
    with ``R/*_right.png`` file by file.
    """
    match = _glob_regex(pattern).match(str(path))
    if match is None:  # glob.glob only returns matching paths; a normalised path may differ
        raise DeepPrunerInputError(f"{path}: does not match the pattern {pattern}")
    return match.groups()


def _match_by_key(lefts: dict[tuple[str, ...], Path], rights: dict[tuple[str, ...], Path],
                  left_src: str, right_src: str,
                  what: Callable[[tuple[str, ...]], str]) -> list[tuple[Path, Path]]:
    """Pairs of equal keys; a file without a partner is an error naming the other side's source."""
    for key, p in lefts.items():
        if key not in rights:
            raise DeepPrunerInputError(f"{p}: no right image {what(key)} in {right_src}")
    for key, p in rights.items():
        if key not in lefts:
            raise DeepPrunerInputError(f"{p}: no left image {what(key)} in {left_src}")
    return [(lefts[k], rights[k]) for k in sorted(lefts, key=lambda k: lefts[k])]


def _match_by_name(lefts: list[Path], rights: list[Path], left_src: str,
                   right_src: str) -> list[tuple[Path, Path]]:
    return _match_by_key({(p.name,): p for p in lefts}, {(p.name,): p for p in rights},
                         left_src, right_src, lambda key: f"named {key[0]!r}")


def find_pairs(left: PathLike, right: PathLike) -> list[tuple[Path, Path]]:
    """Stereo pairs from two image files, two folders or two glob patterns.

    Folders are matched by file name (``left/000001.png`` with ``right/000001.png``); glob
    patterns by the text their wildcards matched (``L/*_left.png`` pairs ``L/7_left.png`` with
    ``R/7_right.png`` of ``R/*_right.png``), so both need the same number of wildcards.  Both
    modes take only files with an image suffix (:data:`~deeppruner.io.IMAGE_SUFFIXES`).  A
    file without a partner raises :class:`DeepPrunerInputError` naming it and the folder or
    pattern searched, as do missing paths and empty folders or patterns.
    """
    left_s, right_s = str(left), str(right)
    if _is_glob(left_s) or _is_glob(right_s):
        if not (_is_glob(left_s) and _is_glob(right_s)):
            raise DeepPrunerInputError(
                f"{left_s if not _is_glob(left_s) else right_s}: LEFT and RIGHT must both be glob "
                "patterns, both folders or both files")
        sides = []
        for pattern in (left_s, right_s):
            found = sorted(Path(p) for p in glob.glob(pattern) if _is_image(Path(p)))
            if not found:
                raise DeepPrunerInputError(
                    f"{pattern}: glob pattern matches no image files ({', '.join(IMAGE_SUFFIXES)})")
            sides.append({glob_key(pattern, p): p for p in found})
        n_left, n_right = (_glob_regex(p).groups for p in (left_s, right_s))
        if n_left != n_right:
            raise DeepPrunerInputError(
                f"{right_s}: has {n_right} wildcard(s) but {left_s} has {n_left}; pairs are matched "
                "by the text the wildcards match, so both patterns need the same number")
        return _match_by_key(sides[0], sides[1], left_s, right_s,
                             lambda key: "matching " + "/".join(repr(k) for k in key))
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
    return _match_by_name(lefts, rights, str(lp), str(rp))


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


def validate_pairs(pairs: Sequence[tuple[Path, Path]], predictor: Any,
                   device: str = "cpu") -> None:
    """Check every pair before anything is computed or written.

    First the sizes and memory of all pairs from their headers (fast), then every image is
    decoded in full, so that a non-image or a truncated file anywhere in a folder or glob
    stops the run before its first output.
    """
    limit = predictor.max_image_size()
    for (left, _), ls in zip(pairs, check_pair_headers(pairs)):
        if limit is not None and (ls[0] > limit[0] or ls[1] > limit[1]):
            raise DeepPrunerInputError(
                f"{left}: image is {ls[1]}x{ls[0]} but the exported model takes at most "
                f"{limit[1]}x{limit[0]} (width x height); export again with a larger --height/--width")
        predictor.check_image_size(left, ls[0], ls[1])
        check_predictor_memory(left, predictor, ls[0], ls[1], device)
    for left, right in pairs:
        for path in (left, right):
            read_image(path)  # decodes every pixel; raises a one-line error for a bad file
