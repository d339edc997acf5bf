"""Middlebury 2014 / 2021 and ETH3D two-view readers.

Both benchmarks store one scene per folder::

    <root>/<scene>/im0.png       left
    <root>/<scene>/im1.png       right
    <root>/<scene>/calib.txt     key=value lines (cam0, cam1, doffs, baseline, width, height,
                                 ndisp, ...)

Middlebury ground truth is ``disp0.pfm`` (2014 ``*-perfect`` folders and 2021 scenes;
``disp0GT.pfm`` in MiddEval3 is accepted too); ``inf`` marks pixels without ground truth.
``calib.txt``'s ``ndisp`` (a bound on the disparity range) is put in ``extra["ndisp"]``.
When a ``mask0nocc.png`` exists (MiddEval3) ``extra["noc"]`` is its 255 pixels.

ETH3D ground truth is ``disp0GT.pfm`` (``inf`` = unknown) and ``mask0nocc.png`` where 255 marks
pixels visible in both views.  The official downloads put the ground truth in a separate tree
(``two_view_training_gt/<scene>/``); pass it as ``gt_root`` or unpack it into the scene
folders.  When ``gt_root`` is not given, a sibling ``two_view_training_gt`` folder is used if
it exists.

``root`` may also be one scene folder.  Scenes are sorted by name; every split is the whole set
(``None`` / ``"all"``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import read_pair, read_disparity
from .base import (StereoDataset, StereoSample, parse_key_values, read_mask,
                   require_dir, require_file, root_path)


def _scene_dirs(root: Path, what: str) -> list[Path]:
    if (root / "im0.png").is_file():
        return [root]
    scenes = sorted(p for p in root.iterdir() if p.is_dir() and (p / "im0.png").is_file())
    if not scenes:
        raise DeepPrunerInputError(f"{root}: no {what} scene folders (with im0.png) found")
    return scenes


def _check_split(split: str | None, dataset: str) -> None:
    if split not in (None, "all", "training"):
        raise DeepPrunerInputError(f"{dataset}: unknown split {split!r} (only 'all')")


def _check_size(path: Path, shape: tuple[int, ...], image: tuple[int, ...]) -> None:
    """Refuse a ground-truth file whose size is not its image's (one line naming the file)."""
    if tuple(shape[:2]) != tuple(image[:2]):
        raise DeepPrunerInputError(
            f"{path}: ground truth is {shape[1]}x{shape[0]} but its image im0.png is "
            f"{image[1]}x{image[0]} (width x height)")


def _read_calib(path: Path) -> dict[str, str]:
    return parse_key_values(path) if path.is_file() else {}


class Middlebury(StereoDataset):
    """Middlebury 2014/2021 scenes: ``im0.png``, ``im1.png``, ``disp0.pfm``, ``calib.txt``."""

    name = "middlebury"

    def __init__(self, root: str | os.PathLike[str], split: str | None = None) -> None:
        super().__init__()
        _check_split(split, self.name)
        self.root = root_path(root, self.name)
        self.items = _scene_dirs(self.root, "Middlebury")

    def load(self, index: int) -> StereoSample:
        """Read scene ``index`` (inf disparities are invalid)."""
        scene: Path = self.items[index]
        left, right = read_pair(scene / "im0.png", require_file(scene / "im1.png", "right image"))
        gt = scene / "disp0.pfm"
        if not gt.is_file() and (scene / "disp0GT.pfm").is_file():
            gt = scene / "disp0GT.pfm"
        disp, valid = read_disparity(require_file(gt, "Middlebury disparity disp0.pfm"))
        calib = _read_calib(scene / "calib.txt")
        extra: dict = {"calib": calib}
        if "ndisp" in calib:
            try:
                extra["ndisp"] = int(float(calib["ndisp"]))
            except ValueError:
                raise DeepPrunerInputError(
                    f"{scene / 'calib.txt'}: ndisp is not a number ({calib['ndisp']!r})") from None
        _check_size(gt, disp.shape, left.shape)
        if (scene / "mask0nocc.png").is_file():
            mask = read_mask(scene / "mask0nocc.png", lambda v: v == 255)
            _check_size(scene / "mask0nocc.png", mask.shape, left.shape)
            extra["noc"] = valid & mask
        return StereoSample(left, right, disp, valid, scene.name, extra)


class ETH3D(StereoDataset):
    """ETH3D two-view scenes: ``im0.png``, ``im1.png``, ``disp0GT.pfm``, ``mask0nocc.png``."""

    name = "eth3d"

    def __init__(self, root: str | os.PathLike[str], split: str | None = None,
                 gt_root: str | os.PathLike[str] | None = None) -> None:
        super().__init__()
        _check_split(split, self.name)
        self.root = root_path(root, self.name)
        if gt_root is not None:
            self.gt_root: Path | None = require_dir(Path(gt_root), "ETH3D ground-truth")
        else:
            sibling = self.root.parent / "two_view_training_gt"
            self.gt_root = sibling if sibling.is_dir() else None
        self.items = _scene_dirs(self.root, "ETH3D")

    def _gt_file(self, scene: Path, name: str) -> Path:
        if (scene / name).is_file() or self.gt_root is None:
            return scene / name
        return self.gt_root / scene.name / name

    def load(self, index: int) -> StereoSample:
        """Read scene ``index``; ``extra["noc"]`` is the mask0nocc 255 region."""
        scene: Path = self.items[index]
        left, right = read_pair(scene / "im0.png", require_file(scene / "im1.png", "right image"))
        gt = require_file(self._gt_file(scene, "disp0GT.pfm"), "ETH3D disparity disp0GT.pfm")
        disp, valid = read_disparity(gt)
        _check_size(gt, disp.shape, left.shape)
        extra: dict = {"calib": _read_calib(scene / "calib.txt")}
        mask_path = self._gt_file(scene, "mask0nocc.png")
        if mask_path.is_file():
            mask = read_mask(mask_path, lambda v: v == 255)
            _check_size(mask_path, mask.shape, left.shape)
            extra["noc"] = valid & mask
        disp = np.where(valid, disp, np.float32(0)).astype(np.float32)
        return StereoSample(left, right, disp, valid, scene.name, extra)
