"""Pairs from seeds: :func:`generate_pair`, the :class:`SyntheticStereo` reader and the SceneFlow-layout writer."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Sequence
import os

import numpy as np

from ...errors import DeepPrunerInputError
from ...io import write_image
from ...io import write_pfm
from ..base import StereoDataset
from ..base import StereoSample
from ..textures import photo_set
from .config import SyntheticConfig
from .geometry import _render
from .v1 import _photometric, _scene
from .v2 import _APPEARANCE, _DEGRADE, _appearance, _blur, _scene_v2, _seed_words, _shift_rows, _stream


def _resolve(size: tuple[int, int] | None, config: SyntheticConfig | None,
             overrides: dict) -> SyntheticConfig:
    cfg = config or SyntheticConfig()
    if size is not None:
        cfg = replace(cfg, height=int(size[0]), width=int(size[1]))
    if overrides:
        unknown = set(overrides) - set(SyntheticConfig.__dataclass_fields__)
        if unknown:
            raise DeepPrunerInputError(f"synthetic: unknown option(s) {', '.join(sorted(unknown))}")
        cfg = replace(cfg, **overrides)  # type: ignore[arg-type]
    if cfg.version not in (1, 2):
        raise DeepPrunerInputError(f"synthetic: version must be 1 or 2, got {cfg.version!r}")
    if cfg.height < 8 or cfg.width < 8:
        raise DeepPrunerInputError(
            f"synthetic: image size {cfg.width}x{cfg.height} is too small (need at least 8x8)")
    if cfg.min_objects < 0 or cfg.max_objects < cfg.min_objects:
        raise DeepPrunerInputError("synthetic: need 0 <= min_objects <= max_objects")
    return cfg


def generate_pair(seed: int | Sequence[int] = 0, size: tuple[int, int] | None = None,
                  config: SyntheticConfig | None = None, name: str | None = None,
                  **overrides: object) -> StereoSample:
    """Generate one stereo pair; ``size`` is (height, width), ``overrides`` set config fields.

    The result has dense exact ``disparity`` (``valid`` all True), ``extra["occluded"]`` and
    ``extra["noc"]`` masks (version 2 adds ``"thin"`` and ``"low_texture"`` masks and the
    applied ``"vertical_shift"`` in px) and is a pure function of ``seed`` and the config.
    Photo textures that are asked for but not installed raise :class:`DeepPrunerInputError`.
    """
    cfg = _resolve(size, config, overrides)
    to8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    label = name if name is not None else f"synthetic-{seed}"
    if cfg.version == 1:
        if cfg.photo_textures:
            photo_set(("matplotlib",))  # raises a one-line "install matplotlib" error
        # Version 1 keeps its single stream, so it reproduces earlier data bit for bit.
        rng = np.random.default_rng(seed)
        surfaces = _scene(rng, cfg)
        left, right, disp, occluded, _ = _render(surfaces, cfg)
        if cfg.photometric:
            left, right = _photometric(rng, left, cfg), _photometric(rng, right, cfg)
        return StereoSample(to8(left), to8(right), disp, np.ones(disp.shape, bool), label,
                            {"occluded": occluded, "noc": ~occluded})

    words = _seed_words(seed)
    photos = photo_set(cfg.texture_sources, cfg.texture_dirs) if cfg.photo_textures else ()
    surfaces = _scene_v2(words, cfg, photos)
    left, right, disp, occluded, owner = _render(surfaces, cfg)
    # Image-level degradations after the exact rendering; the ground truth is not changed.
    deg_l, deg_r = _stream(words, _DEGRADE, 0), _stream(words, _DEGRADE, 1)
    left = _blur(left, deg_l.uniform(0, cfg.blur_sigma)) if cfg.blur_sigma > 0 else left
    right = _blur(right, deg_r.uniform(0, cfg.blur_sigma)) if cfg.blur_sigma > 0 else right
    dy = float(deg_r.uniform(-cfg.vertical_shift, cfg.vertical_shift)) \
        if cfg.vertical_shift > 0 else 0.0
    if dy:
        right = _shift_rows(right, dy)
    if cfg.photometric:
        left = _appearance(_stream(words, _APPEARANCE, 0), left, cfg)
        right = _appearance(_stream(words, _APPEARANCE, 1), right, cfg)
    thin = np.array([s.role == "thin" for s in surfaces])[owner]
    low = np.array([bool(s.low) for s in surfaces])[owner]
    return StereoSample(to8(left), to8(right), disp, np.ones(disp.shape, bool), label,
                        {"occluded": occluded, "noc": ~occluded, "thin": thin,
                         "low_texture": low, "vertical_shift": dy})


class SyntheticStereo(StereoDataset):
    """``count`` generated pairs of ``size`` (height, width); pair ``i`` uses seed ``(seed, i)``.

    ``overrides`` set :class:`SyntheticConfig` fields, e.g. ``version=1`` for the held-out set
    behind the README's numbers or ``texture_dirs=("/usr/share/backgrounds",)``.
    """

    name = "synthetic"

    def __init__(self, count: int = 100, size: tuple[int, int] = (256, 512), seed: int = 0,
                 config: SyntheticConfig | None = None, **overrides: object) -> None:
        super().__init__()
        if count < 0:
            raise DeepPrunerInputError(f"synthetic: count must be >= 0, got {count}")
        cfg = replace(config or SyntheticConfig(), height=int(size[0]), width=int(size[1]))
        self.config = replace(cfg, **overrides) if overrides else cfg  # type: ignore[arg-type]
        self.seed = int(seed)
        self.items = list(range(int(count)))

    def load(self, index: int) -> StereoSample:
        """Generate pair ``index``."""
        return generate_pair((self.seed, index), config=self.config,
                             name=f"synthetic-{self.seed}-{index:06d}")


def write_sceneflow_layout(root: str | os.PathLike[str], count: int,
                           size: tuple[int, int] = (256, 512), seed: int = 0,
                           part: str = "TRAIN", **overrides: object) -> Path:
    """Write ``count`` generated pairs under ``root`` in the FlyingThings3D layout.

    Files: ``frames_cleanpass/<part>/A/<seq>/{left,right}/<frame>.png``,
    ``disparity/<part>/A/<seq>/left/<frame>.pfm`` and the occlusion mask
    ``disparity_occlusions/<part>/A/<seq>/left/<frame>.png`` (255 = occluded); ten frames per
    sequence.  :class:`~deeppruner.data.sceneflow.SceneFlow` reads the folder back.
    """
    part = part.upper()
    if part not in ("TRAIN", "TEST"):
        raise DeepPrunerInputError(f"synthetic: part must be TRAIN or TEST, got {part!r}")
    base = Path(root)
    data = SyntheticStereo(count, size, seed, **overrides)
    for i in range(len(data)):
        sample = data[i]
        rel = Path(part) / "A" / f"{i // 10:04d}"
        frame = f"{i % 10:04d}"
        for folder in ("frames_cleanpass/" + str(rel / "left"),
                       "frames_cleanpass/" + str(rel / "right"),
                       "disparity/" + str(rel / "left"),
                       "disparity_occlusions/" + str(rel / "left")):
            (base / folder).mkdir(parents=True, exist_ok=True)
        write_image(base / "frames_cleanpass" / rel / "left" / f"{frame}.png", sample.left)
        write_image(base / "frames_cleanpass" / rel / "right" / f"{frame}.png", sample.right)
        write_pfm(base / "disparity" / rel / "left" / f"{frame}.pfm", sample.disparity)
        write_image(base / "disparity_occlusions" / rel / "left" / f"{frame}.png",
                    sample.extra["occluded"].astype(np.uint8) * 255)
    return base
