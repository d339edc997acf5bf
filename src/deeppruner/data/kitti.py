"""KITTI 2012 and KITTI 2015 stereo readers.

KITTI 2012 (``data_stereo_flow``)::

    training/colored_0/000000_10.png   left  (194 training pairs, 000000..000193)
    training/colored_1/000000_10.png   right
    training/disp_occ/000000_10.png    all ground truth (16-bit PNG, value/256)
    training/disp_noc/000000_10.png    non-occluded ground truth
    testing/colored_0, testing/colored_1 (195 pairs, no ground truth)

KITTI 2015 (``data_scene_flow``)::

    training/image_2/000000_10.png     left  (200 training pairs, 000000..000199)
    training/image_3/000000_10.png     right
    training/disp_occ_0/000000_10.png  all ground truth
    training/disp_noc_0/000000_10.png  non-occluded ground truth
    training/obj_map/000000_10.png     object map: 0 = background, >0 = foreground object
    testing/image_2, testing/image_3   (200 pairs, no ground truth)

The root is the folder holding ``training/`` (and ``testing/``), or ``training/`` itself.
Only the ``_10`` frames (the reference frames) are used.  The sample's ``disparity``/``valid``
come from ``disp_occ*``; ``extra["noc"]`` is the ``disp_noc*`` valid mask; for 2015
``extra["fg"]`` is ``obj_map > 0`` (KITTI's "fg" evaluation region, "bg" is the rest).

Splits, with frames sorted by their six-digit id:

* ``"training"`` / ``"all"`` / ``None``: every training pair;
* KITTI 2015 ``"train"``: ids 000000..000159 (160 pairs), ``"val"``: ids 000160..000199
  (40 pairs) - the 160/40 contiguous split used to validate DeepPruner (and PSMNet);
* KITTI 2012 ``"train"``: ids 000000..000159 (160), ``"val"``: 000160..000193 (34);
* ``"testing"``: the test pairs, with all-invalid ground truth;
* ``"combined"``: :class:`KittiCombined`, the 394 training pairs of KITTI 2012 (194) followed by
  KITTI 2015 (200) used for fine-tuning before KITTI submissions; its root holds one KITTI 2012
  and one KITTI 2015 folder (any names), recognised by ``colored_0`` / ``image_2``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import read_pair, read_kitti_disparity
from .base import (ConcatDataset, StereoDataset, StereoSample, read_mask,
                   require_dir, require_file, root_path)

TRAIN_COUNT = 160  # first 160 frame ids train, the rest validate


class _Kitti(StereoDataset):
    left_dir = right_dir = occ_dir = noc_dir = ""
    obj_dir: str | None = None
    year = 0

    def __init__(self, root: str | os.PathLike[str], split: str | None = None) -> None:
        super().__init__()
        split = (split or "training").lower()
        if split == "all":
            split = "training"
        if split not in ("training", "train", "val", "testing"):
            raise DeepPrunerInputError(
                f"{self.name}: unknown split {split!r} "
                "(choose from training, train, val, testing, combined)")
        base = root_path(root, self.name)
        part = "testing" if split == "testing" else "training"
        if (base / part / self.left_dir).is_dir():
            base = base / part
        elif not (base / self.left_dir).is_dir():
            raise DeepPrunerInputError(
                f"{base}: not a KITTI {self.year} folder (no {part}/{self.left_dir}/ in it)")
        self.root = base
        self.split = split
        self.has_gt = split != "testing"
        left_folder = require_dir(base / self.left_dir, f"KITTI {self.year} left image")
        require_dir(base / self.right_dir, f"KITTI {self.year} right image")
        if self.has_gt:
            require_dir(base / self.occ_dir, f"KITTI {self.year} disparity")
        ids = sorted(p.name[:-len("_10.png")] for p in left_folder.glob("*_10.png"))
        if split == "train":
            ids = [i for i in ids if i.isdigit() and int(i) < TRAIN_COUNT]
        elif split == "val":
            ids = [i for i in ids if i.isdigit() and int(i) >= TRAIN_COUNT]
        self.items = ids

    def load(self, index: int) -> StereoSample:
        """Read pair ``index`` with its all/noc ground truth (and fg mask for 2015)."""
        frame = f"{self.items[index]}_10.png"
        left, right = read_pair(self.root / self.left_dir / frame,
                                self.root / self.right_dir / frame)
        extra: dict = {"year": self.year}
        if not self.has_gt:
            h, w = left.shape[:2]
            return StereoSample(left, right, np.zeros((h, w), np.float32),
                                np.zeros((h, w), bool), self.items[index], extra)
        disp, valid = read_kitti_disparity(
            require_file(self.root / self.occ_dir / frame, "KITTI disparity"))
        occ_path = self.root / self.occ_dir / frame
        _same_size(occ_path, disp.shape, left.shape[:2], self.root / self.left_dir / frame)
        noc_path = self.root / self.noc_dir / frame
        if noc_path.is_file():
            noc = read_kitti_disparity(noc_path)[1]
            _same_size(noc_path, noc.shape, left.shape[:2], self.root / self.left_dir / frame)
            extra["noc"] = noc & valid
        if self.obj_dir is not None:
            obj_path = self.root / self.obj_dir / frame
            if obj_path.is_file():
                extra["fg"] = read_mask(obj_path, lambda v: v > 0)
                _same_size(obj_path, extra["fg"].shape, left.shape[:2], self.root / self.left_dir / frame)
        return StereoSample(left, right, disp, valid, self.items[index], extra)


def _same_size(path: Path, shape: tuple[int, ...], image: tuple[int, ...], image_path: Path) -> None:
    """Refuse a ground-truth file whose size is not its image's (one line naming both)."""
    if tuple(shape[:2]) != tuple(image[:2]):
        raise DeepPrunerInputError(
            f"{path}: ground truth is {shape[1]}x{shape[0]} but its image {image_path.name} is "
            f"{image[1]}x{image[0]} (width x height)")


class Kitti2012(_Kitti):
    """KITTI 2012 stereo pairs (``colored_0``/``colored_1``, ``disp_occ``/``disp_noc``)."""

    name = "kitti2012"
    left_dir, right_dir, occ_dir, noc_dir = "colored_0", "colored_1", "disp_occ", "disp_noc"
    year = 2012


class Kitti2015(_Kitti):
    """KITTI 2015 stereo pairs (``image_2``/``image_3``, ``disp_occ_0``/``disp_noc_0``,
    ``obj_map`` for the foreground/background split)."""

    name = "kitti2015"
    left_dir, right_dir, occ_dir, noc_dir = "image_2", "image_3", "disp_occ_0", "disp_noc_0"
    obj_dir = "obj_map"
    year = 2015


def _find_kitti_root(root: Path, marker: str) -> Path | None:
    for candidate in [root, *sorted(p for p in root.iterdir() if p.is_dir())]:
        if (candidate / "training" / marker).is_dir() or (candidate / marker).is_dir():
            return candidate
    return None


class KittiCombined(ConcatDataset):
    """KITTI 2012 training (194) followed by KITTI 2015 training (200): 394 pairs."""

    def __init__(self, root: str | os.PathLike[str] | None = None,
                 root2012: str | os.PathLike[str] | None = None,
                 root2015: str | os.PathLike[str] | None = None) -> None:
        if root is not None:
            base = root_path(root, "kitti combined")
            root2012 = root2012 or _find_kitti_root(base, "colored_0")
            root2015 = root2015 or _find_kitti_root(base, "image_2")
        if root2012 is None or root2015 is None:
            missing = "2012 (colored_0)" if root2012 is None else "2015 (image_2)"
            raise DeepPrunerInputError(
                f"{root}: the combined KITTI set needs a KITTI {missing} folder inside it")
        super().__init__([Kitti2012(root2012, "training"), Kitti2015(root2015, "training")],
                         name="kitti-combined")
