"""Checkpoint names and format, and the process RNG states a resumable checkpoint stores."""

from __future__ import annotations

import random
from typing import Any, Mapping

import numpy as np
import torch

CHECKPOINT_NAME = "last.pt"
FINAL_WEIGHTS_NAME = "model.pt"
CHECKPOINT_FORMAT = "deeppruner-train"


def rng_state() -> dict[str, Any]:
    """The Python, NumPy, torch and CUDA random states, for an exact ``--resume``."""
    # Plain types and tensors only: the checkpoint must load with weights_only=True.
    version, mt, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": {"version": int(version), "state": [int(v) for v in mt], "gauss": gauss},
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore the random states that :func:`rng_state` captured."""
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
