"""The synthetic generator's parameters (:class:`SyntheticConfig`) and its version numbers."""

from __future__ import annotations

from dataclasses import dataclass, fields
from dataclasses import replace
import os
from typing import Any, Iterable, Mapping

from ...errors import DeepPrunerInputError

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


#: Fields that :func:`check_options` refuses: the image size, the version and the texture lists
#: have their own training options (``--synthetic-size``, ``--synthetic-version``, ...).
OWN_OPTION_FIELDS: tuple[str, ...] = ("height", "width", "version", "texture_sources", "texture_dirs")

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _coerce(name: str, default: object, value: object) -> object:
    """``value`` as the type of field ``name`` (whose default is ``default``), or an input error."""
    def bad(kind: str) -> DeepPrunerInputError:
        return DeepPrunerInputError(f"synthetic option {name}: expected {kind}, got {value!r}")

    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
            return value.strip().lower() in _TRUE
        raise bad("true or false")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
        raise bad("an integer")
    # float fields, and max_disp (default None: a float or none)
    if default is None and (value is None or (isinstance(value, str) and value.strip().lower() == "none")):
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out = float(value)
    elif isinstance(value, str):
        try:
            out = float(value)
        except ValueError:
            raise bad("a number" + (" or none" if default is None else "")) from None
    else:
        raise bad("a number" + (" or none" if default is None else ""))
    if out != out or out in (float("inf"), float("-inf")):
        raise bad("a finite number")
    return out


def check_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """Validated :class:`SyntheticConfig` overrides, each value converted to its field's type.

    Strings are accepted for every field (as from a command line: ``"false"``, ``"0.5"``,
    ``"none"`` for ``max_disp``), so ``{"thin_structures": "off"}`` and ``{"thin_structures":
    False}`` give the same result.  Unknown fields, the fields in :data:`OWN_OPTION_FIELDS` and
    values of the wrong type or negative numbers raise :class:`DeepPrunerInputError`.
    """
    defaults = {f.name: f.default for f in fields(SyntheticConfig)}
    out: dict[str, Any] = {}
    for name, value in options.items():
        if name in OWN_OPTION_FIELDS:
            raise DeepPrunerInputError(f"synthetic option {name}: set by its own option, not as an override")
        if name not in defaults:
            choices = ", ".join(k for k in defaults if k not in OWN_OPTION_FIELDS)
            raise DeepPrunerInputError(f"unknown synthetic option {name!r}; choose from {choices}")
        typed = _coerce(name, defaults[name], value)
        if isinstance(typed, (int, float)) and not isinstance(typed, bool) and typed < 0:
            raise DeepPrunerInputError(f"synthetic option {name}: must be >= 0, got {value!r}")
        out[name] = typed
    return out


def parse_options(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (e.g. ``thin_structures=false``) as validated overrides (see :func:`check_options`)."""
    raw: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DeepPrunerInputError(f"synthetic option {item!r}: expected KEY=VALUE")
        raw[key.strip()] = value.strip()
    return check_options(raw)
