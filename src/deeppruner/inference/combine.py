"""Several networks on one pair, each pixel taken from the most confident of them.

DeepPruner predicts, beside each pixel's disparity, the width of its pruned search range (the
confidence range predictor's upper minus lower bound), which ``predict`` returns as the
uncertainty.  Two networks trained differently fail in different places, and where one is
unsure the other often is not: taking, per pixel, the disparity of the network with the
narrower range keeps the better of the two more often than either network alone (measured on
synthetic validation sets in ``benchmarks/NOTES_train.md``).  The networks run one after the
other, so the time is their sum and the peak memory the largest of theirs.

``--model best-kitti+fast-kitti`` on the command line builds a :class:`CombinedPredictor`
(see :func:`deeppruner.inference.loading.load_predictor`); the weighted median filter, when
asked for, runs once on the combined map, or with ``--filter joint`` on all the parts' maps
together (:meth:`CombinedPredictor.predict_candidates`), so the filtered map can take a value
from either network wherever the neighbourhood agrees on it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from .predictor import Predictor

__all__ = ["EMBEDDED_FILTER_WEIGHTS", "MODEL_SEPARATOR", "CombinedPredictor", "combine_by_uncertainty",
           "embedded_filter_weight", "split_model_spec"]

MODEL_SEPARATOR = "+"
"""Joins the parts of a combined ``--model`` spec, e.g. ``best-kitti+fast-kitti``."""

EMBEDDED_FILTER_WEIGHTS: Mapping[str, float] = MappingProxyType({"best-kitti": math.exp(-0.5)})
"""Preset -> prior weight of its *embedded* network's candidates in the joint filter (others 1).

The embedded Best's confidence ranges are narrower than its errors warrant next to the embedded
Fast's (on the 300 version-2 validation pairs its own bad-2 is 54.9 % against Fast's 42.4 %),
so its candidates count exp(-0.5) as much: the same as widening its ranges by 5 px before the
filter's exp(-uncertainty / 10 px).  Chosen among exp(-0.25), exp(-0.5), exp(-0.75) on the
validation sets (100 version-1 pairs, 300 of version 2), for each embedded pair from its
introduction to that of 2026-12-18, again for the Fast file of 2026-12-20 02:40 UTC, for the
pair embedded on 2026-12-22, for its Fast of 04:30 UTC that day and for the pair of 2026-12-25
(which reaches to 192 px; the re-averaged files
embedded at 05:15 and at 07:35 UTC, and that of 2026-12-21 22:17 UTC, were scored at exp(-0.5)
only; ``benchmarks/NOTES_train.md``).  It belongs to the embedded Best file it was measured with
(``tests/inference/test_combine.py`` pins the file's checksum), so a checkpoint file, an ONNX
export or random weights get 1."""


def split_model_spec(spec: str | None) -> list[str | None]:
    """The parts of a ``--model`` spec: ``[spec]`` for one model, several for ``a+b``.

    An existing file whose name holds a ``+`` is one model.  Raises
    :class:`~deeppruner.DeepPrunerInputError` for an empty part (``a+``, ``+b``).
    """
    from ..errors import DeepPrunerInputError

    if spec is None or MODEL_SEPARATOR not in spec or Path(spec).is_file():
        return [spec]
    parts = [p.strip() for p in spec.split(MODEL_SEPARATOR)]
    if any(not p for p in parts):
        raise DeepPrunerInputError(f"--model {spec}: empty model name in a '{MODEL_SEPARATOR}'-joined list")
    return list(parts)


def combine_by_uncertainty(disparities: Sequence[np.ndarray],
                           uncertainties: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the disparity whose uncertainty is smallest (the first one on a tie).

    ``disparities`` and ``uncertainties``: equal-length sequences of HxW maps of one size.
    Returns (disparity, uncertainty) float32 HxW, the uncertainty being the chosen one.
    """
    if len(disparities) == 0 or len(disparities) != len(uncertainties):
        raise ValueError(f"combine_by_uncertainty: {len(disparities)} disparities and "
                         f"{len(uncertainties)} uncertainties; need the same number, at least one")
    d = np.stack([np.asarray(a, dtype=np.float32) for a in disparities])
    u = np.stack([np.asarray(a, dtype=np.float32) for a in uncertainties])
    # argmin returns the first minimum, so ties keep the earlier model's value.
    pick = np.argmin(u, axis=0)[None]
    return np.take_along_axis(d, pick, 0)[0], np.take_along_axis(u, pick, 0)[0]


def embedded_filter_weight(preset: str | None, weights: object) -> float:
    """The joint filter's prior weight for ``load_model(preset, weights)``: the
    :data:`EMBEDDED_FILTER_WEIGHTS` entry when ``weights`` is None (the embedded file), else 1."""
    return EMBEDDED_FILTER_WEIGHTS.get(preset, 1.0) if weights is None and preset is not None else 1.0


class CombinedPredictor(Predictor):
    """Runs each of ``parts`` on the pair and keeps, per pixel, the least uncertain disparity.

    ``config`` (used for the memory check and the colour scale) is the part with the largest
    ``max_disp``, the first of those on a tie; ``name``, ``weights_source`` and ``precision`` join
    the parts'.  Every part gets the same PatchMatch ``seed``.
    """

    def __init__(self, parts: Sequence[Predictor]) -> None:
        if len(parts) < 2:
            raise ValueError(f"CombinedPredictor needs at least two predictors, got {len(parts)}")
        self.parts = list(parts)
        self.config = max(self.parts, key=lambda p: float(p.config.max_disp)).config
        self.name = MODEL_SEPARATOR.join(p.name for p in self.parts)
        self.weights_source = MODEL_SEPARATOR.join(str(p.weights_source) for p in self.parts)

    @property
    def precision(self) -> str:
        """The parts' precisions, ``+``-joined when they differ."""
        kinds = [str(getattr(p, "precision", "exact")) for p in self.parts]
        return kinds[0] if len(set(kinds)) == 1 else MODEL_SEPARATOR.join(kinds)

    @property
    def model(self) -> Any:
        """The first part's network (what a single-model caller inspects)."""
        return self.parts[0].model

    def max_image_size(self) -> tuple[int, int] | None:
        """The parts' limits, the smallest height and width of them (None when none has one)."""
        limits = [lim for lim in (p.max_image_size() for p in self.parts) if lim is not None]
        return (min(h for h, _ in limits), min(w for _, w in limits)) if limits else None

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """Every part's check."""
        for p in self.parts:
            p.check_image_size(name, height, width)

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Each part's prediction, combined by :func:`combine_by_uncertainty`."""
        return self.pick_candidate(*self.predict_candidates(left_rgb, right_rgb, seed=seed))

    def pick_candidate(self, disparities: np.ndarray,
                       uncertainties: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The parts' (parts, H, W) maps combined by :func:`combine_by_uncertainty`."""
        return combine_by_uncertainty(list(disparities), list(uncertainties))

    def candidate_weights(self) -> tuple[float, ...]:
        """Each part's :attr:`~deeppruner.inference.predictor.Predictor.filter_weight`, in part order."""
        return tuple(float(p.filter_weight) for p in self.parts)

    def predict_candidates(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Every part's (disparity, uncertainty), stacked to (parts, H, W) float32 in part order."""
        outputs = [p.predict(left_rgb, right_rgb, seed=seed) for p in self.parts]
        return (np.stack([np.asarray(d, dtype=np.float32) for d, _ in outputs]),
                np.stack([np.asarray(u, dtype=np.float32) for _, u in outputs]))
