"""SceneFlow (FlyingThings3D, Driving, Monkaa) reader.

Layout of one subset folder (as unpacked from the official archives)::

    <subset>/frames_cleanpass/<scene path>/left/0006.png     (or frames_finalpass)
    <subset>/frames_cleanpass/<scene path>/right/0006.png
    <subset>/disparity/<scene path>/left/0006.pfm
    <subset>/disparity_occlusions/<scene path>/left/0006.png (optional, 255 = occluded)

``<scene path>`` is ``TRAIN|TEST/A|B|C/0000`` for FlyingThings3D,
``15mm_focallength/scene_forwards/fast`` (etc.) for Driving and ``a_rain_of_stones_x2``
(etc.) for Monkaa.  The root given to :class:`SceneFlow` is either one subset folder (it holds
``frames_*pass`` and ``disparity``) or a folder whose sub-folders are subsets (any names, e.g.
``FlyingThings3D``, ``Driving``, ``Monkaa``).

Splits (the standard ones of PSMNet / DeepPruner):

* ``"train"``: FlyingThings3D ``TRAIN`` + all of Driving + all of Monkaa (35,454 pairs in full);
* ``"test"``: FlyingThings3D ``TEST`` (4,370 pairs in full), the SceneFlow test set;
* ``None`` or ``"all"``: everything found.

A subset is recognised as FlyingThings3D when the top level of its pass folder has ``TRAIN``
or ``TEST``; other subsets have no test part.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import DeepPrunerInputError
from ..io import IMAGE_SUFFIXES, read_disparity, read_pair
from .base import (StereoDataset, StereoSample, read_mask,
                   require_dir, root_path)

SPLITS = ("all", "train", "test")
PASSES = ("clean", "final")


def _subset_roots(root: Path, pass_name: str) -> list[Path]:
    folder = f"frames_{pass_name}pass"
    if (root / folder).is_dir():
        return [root]
    found = sorted(p for p in root.iterdir() if p.is_dir() and (p / folder).is_dir())
    if not found:
        raise DeepPrunerInputError(
            f"{root}: not a SceneFlow folder (no {folder}/ in it or in its sub-folders)")
    return found


class SceneFlow(StereoDataset):
    """SceneFlow pairs with PFM disparity; see the module docstring for layout and splits."""

    name = "sceneflow"

    def __init__(self, root: str | os.PathLike[str], split: str | None = None,
                 pass_name: str = "clean") -> None:
        super().__init__()
        split = (split or "all").lower()
        if split not in SPLITS:
            raise DeepPrunerInputError(
                f"sceneflow: unknown split {split!r} (choose from {', '.join(SPLITS)})")
        if pass_name not in PASSES:
            raise DeepPrunerInputError(
                f"sceneflow: unknown pass {pass_name!r} (choose clean or final)")
        self.root = root_path(root, "sceneflow")
        self.split = split
        for subset in _subset_roots(self.root, pass_name):
            frames = subset / f"frames_{pass_name}pass"
            disp_root = require_dir(subset / "disparity", "SceneFlow disparity")
            things = (frames / "TRAIN").is_dir() or (frames / "TEST").is_dir()
            for dirpath, dirnames, filenames in os.walk(frames):
                dirnames.sort()
                here = Path(dirpath)
                if here.name != "left":
                    continue
                rel = here.parent.relative_to(frames)
                part = rel.parts[0].upper() if things and rel.parts else "TRAIN"
                if split == "train" and part != "TRAIN" or split == "test" and part != "TEST":
                    continue
                for fname in sorted(filenames):
                    if Path(fname).suffix.lower() not in IMAGE_SUFFIXES:
                        continue
                    stem = Path(fname).stem
                    self.items.append((
                        here / fname,
                        here.parent / "right" / fname,
                        disp_root / rel / "left" / f"{stem}.pfm",
                        subset / "disparity_occlusions" / rel / "left" / f"{stem}.png",
                        f"{subset.name}/{rel.as_posix()}/{stem}",
                        subset.name,
                    ))

    def load(self, index: int) -> StereoSample:
        """Read pair ``index``: images, disparity, and the occlusion mask when present."""
        left_path, right_path, disp_path, occ_path, name, subset = self.items[index]
        left, right = read_pair(left_path, right_path)
        disp, valid = read_disparity(disp_path)
        # SceneFlow ground truth is dense; only non-finite values are dropped.
        extra: dict = {"subset": subset}
        if disp.shape[:2] != left.shape[:2]:
            raise DeepPrunerInputError(
                f"{disp_path}: ground truth is {disp.shape[1]}x{disp.shape[0]} but its image "
                f"{left_path.name} is {left.shape[1]}x{left.shape[0]} (width x height)")
        if occ_path.is_file():
            occluded = read_mask(occ_path, lambda v: v > 127)
            if occluded.shape != left.shape[:2]:
                raise DeepPrunerInputError(
                    f"{occ_path}: occlusion mask is {occluded.shape[1]}x{occluded.shape[0]} but its image "
                    f"{left_path.name} is {left.shape[1]}x{left.shape[0]} (width x height)")
            extra["noc"] = valid & ~occluded
        return StereoSample(left, right, disp, valid, name, extra)
