"""The sample type every reader returns and helpers shared by the readers."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..errors import DeepPrunerInputError

@dataclass
class StereoSample:
    """One rectified stereo pair with ground truth.

    ``disparity[y, x] = d`` means the surface point at left pixel ``x`` is at ``x - d`` in the
    right image.  ``valid`` marks pixels with ground truth.  ``extra`` holds optional masks and
    metadata: ``"noc"`` (bool, valid and not occluded), ``"fg"`` (bool, KITTI 2015 foreground
    objects), ``"ndisp"`` (Middlebury disparity range), ``"subset"``, ``"calib"`` ...
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray
    name: str
    extra: dict[str, Any] = field(default_factory=dict)

    def check(self) -> "StereoSample":
        """Raise DeepPrunerInputError when the arrays do not fit together; return self."""
        h, w = self.left.shape[:2]
        for label, arr in (("right image", self.right), ("disparity", self.disparity),
                           ("valid mask", self.valid)):
            if arr.shape[:2] != (h, w):
                raise DeepPrunerInputError(
                    f"{self.name}: {label} is {arr.shape[1]}x{arr.shape[0]}, "
                    f"left image is {w}x{h}")
        for key, arr in self.extra.items():
            if isinstance(arr, np.ndarray) and arr.ndim >= 2 and arr.shape[:2] != (h, w):
                raise DeepPrunerInputError(
                    f"{self.name}: {key} mask is {arr.shape[1]}x{arr.shape[0]}, "
                    f"left image is {w}x{h}")
        return self


class StereoDataset:
    """A list of samples loaded lazily by ``load(index)``; subclasses fill ``self.items``."""

    name: str = "stereo"

    def __init__(self) -> None:
        self.items: list[Any] = []

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> StereoSample:
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"dataset index must be an integer, got {type(index).__name__}")
        n = len(self.items)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"index {index} out of range for {self.name} dataset of {n} samples")
        return self.load(int(index)).check()

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def load(self, index: int) -> StereoSample:  # pragma: no cover - abstract
        """Read sample ``index`` from disk."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({len(self)} samples)"


class Subset(StereoDataset):
    """The samples of ``base`` at ``indices`` (in that order)."""

    def __init__(self, base: StereoDataset, indices: Sequence[int], name: str | None = None):
        super().__init__()
        self.base = base
        self.items = list(indices)
        self.name = name or base.name

    def load(self, index: int) -> StereoSample:
        """Read the ``index``-th selected sample of the base dataset."""
        return self.base[self.items[index]]


class ConcatDataset(StereoDataset):
    """Several datasets one after the other.

    A sample's name gets its part's name in front (``kitti2012/000000``), so samples of
    different parts that share a file name (KITTI 2012 and 2015 both have ``000000``) stay
    distinct in reports and output file names.
    """

    def __init__(self, parts: Sequence[StereoDataset], name: str = "concat"):
        super().__init__()
        self.parts = list(parts)
        self.items = [(p, i) for p, part in enumerate(self.parts) for i in range(len(part))]
        self.name = name

    def load(self, index: int) -> StereoSample:
        """Read sample ``index`` from whichever part holds it."""
        part, i = self.items[index]
        sample = self.parts[part][i]
        sample.name = f"{self.parts[part].name}/{sample.name}"
        return sample


def require_dir(path: Path, what: str) -> Path:
    """Return ``path`` if it is a folder, else raise a DeepPrunerInputError about ``what``."""
    if not path.exists():
        raise DeepPrunerInputError(f"{path}: {what} folder not found")
    if not path.is_dir():
        raise DeepPrunerInputError(f"{path}: expected a {what} folder, found a file")
    return path


def require_file(path: Path, what: str) -> Path:
    """Return ``path`` if it is a file, else raise a DeepPrunerInputError about ``what``."""
    if not path.is_file():
        raise DeepPrunerInputError(f"{path}: {what} not found")
    return path


def read_mask(path: Path, test: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Read a grey mask PNG and apply ``test`` to its values (any bit depth)."""
    from ..io import read_raw_image

    arr = read_raw_image(path)
    if arr.ndim == 3:
        arr = arr[:, :, 0]
    return np.asarray(test(arr.astype(np.int64)), dtype=bool)


def parse_key_values(path: Path) -> dict[str, str]:
    """Parse a ``key=value`` per line text file (Middlebury/ETH3D ``calib.txt``)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise DeepPrunerInputError(f"{path}: cannot read ({exc.strerror})") from None
    out: dict[str, str] = {}
    for line in text.splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def root_path(root: str | os.PathLike[str] | None, dataset: str) -> Path:
    """The dataset root as a Path; a missing root is a DeepPrunerInputError."""
    if root is None:
        raise DeepPrunerInputError(f"{dataset}: a dataset root folder is required")
    return require_dir(Path(root), f"{dataset} dataset root")
