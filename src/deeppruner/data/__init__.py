"""Stereo data: benchmark readers, a synthetic generator and a torch training adapter.

Every reader is a sequence of :class:`StereoSample` (``len(ds)``, ``ds[i]``);
:func:`open_dataset` picks one by name.

May import: ``io``, ``errors``; never ``inference``, ``evaluation``, ``training``, ``cli``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..errors import DeepPrunerInputError
from .base import ConcatDataset, StereoDataset, StereoSample, Subset
from .kitti import Kitti2012, Kitti2015, KittiCombined
from .middlebury import ETH3D, Middlebury
from .sceneflow import SceneFlow
from .synthetic import SyntheticConfig, SyntheticStereo, generate_pair, write_sceneflow_layout
from ..io import normalize_image
from .torch_dataset import StereoTorchDataset

DATASETS: tuple[str, ...] = ("sceneflow", "kitti2012", "kitti2015", "middlebury", "eth3d",
                             "synthetic")

__all__ = [
    "DATASETS", "StereoSample", "StereoDataset", "Subset", "ConcatDataset", "SceneFlow",
    "Kitti2012", "Kitti2015", "KittiCombined", "Middlebury", "ETH3D", "SyntheticConfig",
    "SyntheticStereo", "generate_pair", "write_sceneflow_layout", "StereoTorchDataset",
    "normalize_image", "open_dataset",
]


def open_dataset(name: str, root: str | os.PathLike[str] | None = None,
                 split: str | None = None, root_option: str = "--root", **kwargs: Any) -> StereoDataset:
    """Open dataset ``name`` (one of :data:`DATASETS`) at ``root``.

    ``split`` is reader specific (see each reader's docs); ``split="combined"`` with
    ``kitti2012``/``kitti2015`` gives the 394-pair KITTI 2012+2015 training set.  For
    ``synthetic``, a ``root`` is a folder written by :func:`write_sceneflow_layout` (read with
    the SceneFlow reader); without one, pairs are generated on the fly (``kwargs`` go to
    :class:`SyntheticStereo`, e.g. ``count``, ``size``, ``seed``).  ``root_option`` is the
    command-line option that gave ``root``, for the error messages.
    """
    key = name.lower().replace("-", "").replace("_", "")
    if key in ("kitti2012", "kitti2015", "kitti") and (split or "").lower() == "combined":
        return KittiCombined(root, **kwargs)
    if key == "sceneflow":
        return SceneFlow(_need(root, name), split, **kwargs)
    if key == "kitti2012":
        return Kitti2012(_need(root, name), split, **kwargs)
    if key == "kitti2015":
        return Kitti2015(_need(root, name), split, **kwargs)
    if key == "middlebury":
        return Middlebury(_need(root, name), split, **kwargs)
    if key == "eth3d":
        return ETH3D(_need(root, name), split, **kwargs)
    if key == "synthetic":
        if root is not None:
            ds = _synthetic_folder(Path(root), split, root_option, **kwargs)
            ds.name = "synthetic"
            return ds
        if split not in (None, "all"):
            raise DeepPrunerInputError(
                f"synthetic: split {split!r} needs a generated folder (--root)")
        return SyntheticStereo(**kwargs)
    raise DeepPrunerInputError(
        f"unknown dataset {name!r} (choose from {', '.join(DATASETS)})")


def _synthetic_folder(root: Path, split: str | None, option: str, **kwargs: Any) -> StereoDataset:
    """A folder written by :func:`write_sceneflow_layout`; errors say what ``option`` means here."""
    meaning = (f"for the synthetic set, {option} is a folder written by "
               f"deeppruner.data.write_sceneflow_layout; without {option} pairs are generated on the fly")
    if not root.exists():
        raise DeepPrunerInputError(f"{root}: {option} folder not found ({meaning})")
    if not root.is_dir():
        raise DeepPrunerInputError(f"{root}: {option} is a file, not a folder ({meaning})")
    try:
        return SceneFlow(root, split, **kwargs)
    except DeepPrunerInputError as exc:
        if "not a SceneFlow folder" not in str(exc):
            raise
        raise DeepPrunerInputError(
            f"{root}: not a generated synthetic folder, no frames_cleanpass/ in it ({meaning})") from None


def _need(root: str | os.PathLike[str] | None, name: str) -> Path:
    if root is None:
        raise DeepPrunerInputError(f"{name}: a dataset root folder is required (--root)")
    return Path(root)
