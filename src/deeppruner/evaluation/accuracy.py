"""Accuracy beside speed: trained networks scored on a small held-out synthetic set.

Used by ``deeppruner benchmark --accuracy N``: pairs ``0..N-1`` of
``SyntheticStereo(N, (256, 512), seed=0, version=1)`` (the held-out world: training data
uses other seeds), EPE and D1 over valid pixels, averaged per pair, of the networks' own maps (``--filter none``:
the benchmark is about the networks).  Networks without trained
weights (a preset that ships none, PSMNet without ``--psmnet-weights``) are left out, not
scored with random weights.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

HELD_OUT_SIZE = (256, 512)


def held_out_accuracy(names: Sequence[str], count: int, precision: str, device: str = "cpu",
                      psmnet_weights: str | None = None) -> dict[str, dict[str, Any]]:
    """``{name: {"weights", "pairs", "epe", "d1"}}`` for each network with trained weights."""
    from ..data import SyntheticStereo
    from ..inference.loading import load_predictor
    from .metrics import d1, epe

    data = SyntheticStereo(count, HELD_OUT_SIZE, seed=0, version=1)
    samples = [data[i] for i in range(len(data))]
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        if name == "psmnet":
            if psmnet_weights is None:
                continue
            predictor = load_predictor(psmnet_weights, "psmnet", device=device, precision=precision,
                                       filter="none", align="off", scale=1.0)
        else:
            predictor = load_predictor(name, device=device, precision=precision, filter="none", align="off", scale=1.0)
        if predictor.weights_source == "random initialisation":
            continue
        scores = []
        for sample in samples:
            disparity, _ = predictor.predict(sample.left, sample.right)
            scores.append((epe(disparity, sample.disparity, sample.valid),
                           d1(disparity, sample.disparity, sample.valid)))
        mean_epe, mean_d1 = np.mean(scores, axis=0)
        out[name] = {"weights": predictor.weights_source, "pairs": len(samples),
                     "epe": float(mean_epe), "d1": float(mean_d1)}
    return out
