"""The synthetic generator's parameters (:class:`SyntheticConfig`) and its version numbers."""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import replace
import os
from typing import Iterable




LATEST_VERSION = 2


_TEXTURE_SOURCES = ("matplotlib",)


def str_tuple(value: str | os.PathLike[str] | Iterable[str | os.PathLike[str]]) -> tuple[str, ...]:
    """Texture sources or folders as a hashable tuple of str, for a frozen config field.

    They may come as one name or path, or as a list of them (command line, JSON); a single
    string is one entry, not a sequence of characters.
    """
    values = (value,) if isinstance(value, (str, os.PathLike)) else value
    return tuple(str(v) for v in values)


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the scene generator (see the module docstring for the two versions).

    ``max_disp`` defaults to ``min(192, width / 4)``.  Fields marked *v2* are ignored by
    ``version=1``, which keeps its original scene model and single random stream.

    * ``photo_textures``: use photographs as textures (v1: matplotlib's; v2: ``texture_sources``
      and ``texture_dirs``); a requested source that is not installed is an error.
    * ``texture_sources`` (v2): names from :data:`deeppruner.data.textures.PHOTO_SOURCES`
      (``"matplotlib"``, ``"skimage"``); ``texture_dirs`` (v2): folders of photographs.
    * ``photo_fraction`` (v2): share of surfaces textured with a photograph when there are any.
    * ``low_texture_planes``, ``thin_structures``, ``stacked_objects``, ``repeated_patterns``
      (v2): room walls/floor/table tops with weak smooth texture; poles, wires and legs a few
      px wide; objects placed in front of other objects; stripe/tile/grid/checker textures.
    * ``photometric``: per-view gain and bias (v2 also gamma and vignetting) and sensor noise.
    * ``blur_sigma`` (v2): per-view Gaussian defocus, sigma drawn in ``[0, blur_sigma]`` px.
    * ``vertical_shift`` (v2): the right image is resampled at rows ``y + dy`` with
      ``|dy| <= vertical_shift`` px; the ground truth stays purely horizontal.
    """

    height: int = 256
    width: int = 512
    max_disp: float | None = None
    version: int = LATEST_VERSION
    min_objects: int = 3
    max_objects: int = 8
    curved_fraction: float = 0.5
    photo_textures: bool = True
    texture_sources: tuple[str, ...] = _TEXTURE_SOURCES
    texture_dirs: tuple[str, ...] = ()
    photo_fraction: float = 0.5
    low_texture_planes: bool = True
    thin_structures: bool = True
    stacked_objects: bool = True
    repeated_patterns: bool = True
    photometric: bool = True
    gain_range: float = 0.15
    bias_range: float = 12.0
    gamma_range: float = 0.15
    vignetting: float = 0.3
    noise_std: float = 2.0
    blur_sigma: float = 0.8
    vertical_shift: float = 0.5

    def __post_init__(self) -> None:
        for key in ("texture_sources", "texture_dirs"):
            object.__setattr__(self, key, str_tuple(getattr(self, key)))

    def resolved_max_disp(self) -> float:
        """The maximum disparity in pixels."""
        if self.max_disp is not None:
            return float(self.max_disp)
        return float(min(192.0, self.width / 4.0))

    def clean(self) -> "SyntheticConfig":
        """This configuration with every appearance change off (photometric, blur, shift)."""
        return replace(self, photometric=False, blur_sigma=0.0, vertical_shift=0.0)
