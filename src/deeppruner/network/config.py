"""Frozen configurations of the DeepPruner variants.

A configuration is an immutable value passed to :class:`deeppruner.DeepPruner`; nothing reads
mutable global state.  Four presets correspond to the four released official checkpoints:

============== ======= ================= ==============================
name           variant cost-volume scale post-CRP sampler
============== ======= ================= ==============================
best-kitti     best    1/4               uniform
best-sceneflow best    1/4               patch_match
fast-kitti     fast    1/8               uniform
fast-sceneflow fast    1/8               patch_match
============== ======= ================= ==============================

The ablations of the paper's Table 4 are switches on the same dataclass (``use_crp``,
``use_refinement``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Variant = Literal["best", "fast"]
Sampler = Literal["uniform", "patch_match"]
Axis = Literal["horizontal", "vertical"]

PRESETS: tuple[str, ...] = ("best-kitti", "best-sceneflow", "fast-kitti", "fast-sceneflow")


# The network that load_model(), benchmark and export use when none is named, and the first part
# of DEFAULT_MODEL (network/model.DEFAULT_WEIGHTS holds its embedded weights).
DEFAULT_PRESET = "best-kitti"

# What predict, evaluate, demo and serve run when no model is named: both embedded networks,
# each pixel from the less uncertain (deeppruner.inference.combine; kept here, beside
# DEFAULT_PRESET, because the command line's help reads it without importing torch).
DEFAULT_MODEL = DEFAULT_PRESET + "+fast-kitti"

@dataclass(frozen=True)
class PatchMatchConfig:
    """Settings of the differentiable PatchMatch (paper section 3.2).

    ``propagation_axes`` lists the axis of each propagation step inside one iteration: the
    paper's horizontal-then-vertical order, which the reference fixtures confirm.
    """

    sample_count: int = 12
    iteration_count: int = 2
    propagation_filter_size: int = 3
    temperature: float = 7.0
    propagation_axes: tuple[Axis, ...] = ("horizontal", "vertical")


@dataclass(frozen=True)
class DeepPrunerConfig:
    """Full description of one DeepPruner network.

    Disparities inside the network live in pixels of the cost-volume level (1/4 for Best,
    1/8 for Fast); ``max_disp`` is given in full-resolution pixels.
    """

    variant: Variant = "best"
    post_crp_sampler: Sampler = "uniform"
    max_disp: int = 192
    patch_match: PatchMatchConfig = field(default_factory=PatchMatchConfig)
    post_crp_sample_count: int = 7
    hourglass_planes: int = 16
    feature_planes: int = 32
    use_crp: bool = True
    use_refinement: bool = True

    def __post_init__(self) -> None:
        if self.variant not in ("best", "fast"):
            raise ValueError(f"variant must be 'best' or 'fast', got {self.variant!r}")
        if self.post_crp_sampler not in ("uniform", "patch_match"):
            raise ValueError(
                f"post_crp_sampler must be 'uniform' or 'patch_match', got {self.post_crp_sampler!r}"
            )
        if self.max_disp <= 0 or self.max_disp % self.scale:
            raise ValueError(f"max_disp must be a positive multiple of {self.scale}, got {self.max_disp}")
        if self.patch_match.propagation_filter_size % 2 != 1:
            raise ValueError("propagation_filter_size must be odd")

    @property
    def scale(self) -> int:
        """Downsampling factor of the cost-volume level (4 for Best, 8 for Fast)."""
        return 4 if self.variant == "best" else 8

    @property
    def level_max_disp(self) -> int:
        """Largest disparity in pixels of the cost-volume level."""
        return self.max_disp // self.scale

    @property
    def size_multiple(self) -> int:
        """Input height and width must be multiples of this (three hourglass strides)."""
        return self.scale * 8

    @property
    def min_size(self) -> int:
        """Smallest input height and width (the largest SPP pooling window must fit)."""
        return 256

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """Network input size for a ``height`` x ``width`` image: rounded up to
        :attr:`size_multiple`, at least :attr:`min_size` (what ``predict`` pads to)."""
        m, lo = self.size_multiple, self.min_size
        return max(lo, -(-height // m) * m), max(lo, -(-width // m) * m)

    @property
    def refinement_planes(self) -> tuple[int, ...]:
        """Channels of the left-image features used by each refinement stage, coarse first."""
        return (32,) if self.variant == "best" else (64, 32)

    @classmethod
    def preset(cls, name: str) -> "DeepPrunerConfig":
        """Return the configuration of a named preset (see :data:`PRESETS`)."""
        try:
            variant, dataset = name.split("-")
        except ValueError:
            variant, dataset = "", ""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
        sampler: Sampler = "uniform" if dataset == "kitti" else "patch_match"
        return cls(variant=variant, post_crp_sampler=sampler)  # type: ignore[arg-type]

    def replace(self, **changes: Any) -> "DeepPrunerConfig":
        """Return a copy with some fields changed (the config itself is immutable)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, suitable for checkpoints (``weights_only`` loading)."""
        d = dataclasses.asdict(self)
        d["patch_match"]["propagation_axes"] = list(self.patch_match.propagation_axes)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "DeepPrunerConfig":
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        pm = dict(data.pop("patch_match", {}))
        if "propagation_axes" in pm:
            pm["propagation_axes"] = tuple(pm["propagation_axes"])
        return cls(patch_match=PatchMatchConfig(**pm), **data)
