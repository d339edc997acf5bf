"""torch.hub entry point: ``torch.hub.load(repo_dir, "deeppruner", preset="fast-kitti", source="local")``.

Returns a ready model: eval mode, the embedded default weights where the package ships them
(``fast-kitti``) or the weights of a checkpoint file given as ``weights=``; other presets without
``weights`` have random weights (``model.weights_source`` says so).  Works from a plain clone:
the package is imported from ``src/`` when it is not installed.
"""

from __future__ import annotations

import sys
from pathlib import Path

dependencies = ["torch", "numpy"]

_SRC = Path(__file__).resolve().parent / "src"


def _package():
    """The ``deeppruner`` package of this checkout (``src/`` first on the path)."""
    if str(_SRC) not in sys.path:
        sys.path.insert(0, str(_SRC))
    import deeppruner

    return deeppruner


def deeppruner(preset: str | None = None, weights: str | None = None, device: str = "cpu"):
    """DeepPruner of ``preset`` (one of ``deeppruner.PRESETS``; default the package's default
    preset, ``fast-kitti``), eval mode, on ``device``.

    ``weights`` is an official checkpoint (``DeepPruner-best-kitti.tar``) or one saved by
    ``deeppruner.network.weights.save_weights``; by default the embedded weights where shipped.
    """
    package = _package()
    if preset is None:
        from deeppruner.network.config import DEFAULT_PRESET

        preset = DEFAULT_PRESET
    if preset not in package.PRESETS:
        raise package.DeepPrunerInputError(
            f"preset: unknown preset {preset!r}; choose one of {', '.join(package.PRESETS)}")
    return package.load_model(preset, weights=weights, device=device)
