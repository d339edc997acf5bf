"""Photographs used as surface textures by the synthetic stereo generator.

Every source is a *fixed list of files*, so the set of photographs (and therefore the generated
data) does not depend on which other files a package version happens to ship:

* ``"matplotlib"``: the two photographs in matplotlib's ``mpl-data/sample_data``
  (``Minduka_Present_Blue_Pack.png``, ``grace_hopper.jpg``).
* ``"skimage"``: the photographs bundled in the scikit-image wheel (``skimage/data``; all load
  offline, nothing is downloaded).  The wheel's ``motorcycle_left/right`` stereo pair and the
  microscopy, astronomy and synthetic test images are deliberately not used.
* a folder given by the user (``texture_dirs``): every ``.png``/``.jpg``/``.jpeg``/``.bmp``/
  ``.webp`` file below it, in sorted path order (e.g. Debian's ``ukui-wallpapers`` package
  installs photographs in ``/usr/share/backgrounds``).  Never point it at stereo pairs.

Packages are located with :func:`importlib.util.find_spec` and the files read with Pillow, so
neither matplotlib nor scikit-image is imported.  A source that is asked for but missing raises
a one-line :class:`~deeppruner.errors.DeepPrunerInputError` saying what to install: the data
never silently changes with what is installed.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import IMAGE_SUFFIXES

__all__ = ["PHOTO_SOURCES", "load_photo", "photo_set"]

# Source name -> (importable package, folder inside it, files, what to install).
PHOTO_SOURCES: dict[str, tuple[str, str, tuple[str, ...], str]] = {
    "matplotlib": ("matplotlib", "mpl-data/sample_data",
                   ("Minduka_Present_Blue_Pack.png", "grace_hopper.jpg"),
                   "pip install matplotlib (or deeppruner[plot])"),
    "skimage": ("skimage", "data",
                ("astronaut.png", "brick.png", "camera.png", "chelsea.png", "coffee.png",
                 "coins.png", "color.png", "grass.png", "gravel.png", "moon.png", "page.png",
                 "rocket.jpg", "text.png"),
                "pip install scikit-image"),
}

# Large wallpapers are shrunk on load: textures are crops of at most a few hundred pixels, and
# keeping 4K images in memory in every DataLoader worker would cost hundreds of MB.
_MAX_SIDE = 1024


def load_photo(path: str | Path) -> np.ndarray:
    """Read one image as float32 HxWx3 (grey images are replicated), longest side <= 1024."""
    from PIL import Image

    with Image.open(path) as img:
        img = img.convert("RGB")
        scale = _MAX_SIDE / max(img.size)
        if scale < 1.0:
            img = img.resize((max(1, round(img.size[0] * scale)),
                              max(1, round(img.size[1] * scale))), Image.BILINEAR)
        return np.asarray(img, dtype=np.float32)


def _package_files(source: str) -> list[Path]:
    package, sub, names, install = PHOTO_SOURCES[source]
    spec = importlib.util.find_spec(package)
    folders = [Path(p) / sub for p in (spec.submodule_search_locations or [])] if spec else []
    found = []
    for name in names:
        hits = [f / name for f in folders if (f / name).is_file()]
        if not hits:
            raise DeepPrunerInputError(
                f"synthetic: photo textures from {source!r} need {package} with its bundled "
                f"{name}: {install}, or drop {source!r} from texture_sources")
        found.append(hits[0])
    return found


def _folder_files(folder: str) -> list[Path]:
    root = Path(folder).expanduser()
    if not root.is_dir():
        raise DeepPrunerInputError(f"synthetic: texture folder {folder} does not exist")
    files = sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DeepPrunerInputError(f"synthetic: texture folder {folder} holds no images "
                                   f"({', '.join(IMAGE_SUFFIXES)})")
    return files


@functools.lru_cache(maxsize=8)
def photo_set(sources: tuple[str, ...], dirs: tuple[str, ...] = ()) -> tuple[np.ndarray, ...]:
    """The photographs of ``sources`` (names in :data:`PHOTO_SOURCES`) and folders ``dirs``.

    Order is fixed (sources first, in the given order, then folders), so a texture index drawn
    from a seeded generator always picks the same image.  Unreadable or tiny (< 64 px) files in
    a folder are skipped; a missing package file raises :class:`DeepPrunerInputError`.
    """
    photos: list[np.ndarray] = []
    for source in sources:
        if source not in PHOTO_SOURCES:
            raise DeepPrunerInputError(
                f"synthetic: unknown texture source {source!r} "
                f"(choose from {', '.join(PHOTO_SOURCES)}, or use texture_dirs)")
        photos.extend(load_photo(p) for p in _package_files(source))
    for folder in dirs:
        for path in _folder_files(str(folder)):
            try:
                arr = load_photo(path)
            except OSError:
                continue
            if min(arr.shape[:2]) >= 64:
                photos.append(arr)
    return tuple(photos)
