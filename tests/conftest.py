"""Shared test fixtures: small thread count (2-core CI), the vendored reference fixtures.

The reference fixtures (``tests/fixtures/*.npz``, see ``tests/fixtures/README.md``) were
recorded from the authors' official code; they live inside the repository so that a fresh
clone's tests need nothing outside it.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import torch

torch.set_num_threads(2)

# The reference fixtures and the presets they were recorded with (tests/network/test_golden.py).
CASES = [("official_best_kitti_256x320_s0.npz", "best-kitti"),
         ("official_fast_sceneflow_256x320_s0.npz", "fast-sceneflow")]

# bfloat16 convolutions need AVX512-BF16 or AMX; elsewhere --precision bf16 is a clear error.
HAS_BF16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())

GOLDEN_DIR = Path(__file__).resolve().parent / "fixtures"

# Keys holding a list of tensors, stored flat as ``<key>/<index>``.
_LIST_KEYS = ("patch_match_noise", "features_left", "features_right", "patch_match_outputs",
              "min_disparity_predictor_output", "max_disparity_predictor_output",
              "cost_aggregator_output")


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    """Folder of the vendored official-implementation fixtures (``tests/fixtures``)."""
    if not GOLDEN_DIR.is_dir():
        pytest.fail(f"reference fixtures not found at {GOLDEN_DIR}")
    return GOLDEN_DIR


def read_fixture(path: Path) -> dict[str, Any]:
    """A compact ``.npz`` fixture as a dict of tensors (no pickle).

    ``state_dict`` holds the dequantised official weights (``q * 2**e``, exact in float32),
    list keys hold their tensors in recorded order, ``outputs`` the full-resolution maps;
    ``variant``, ``post_crp_sampler``, ``config`` come from the embedded ``meta.json``.
    """
    with np.load(path, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    meta = json.loads(arrays.pop("meta.json").tobytes().decode("utf-8"))
    data: dict[str, Any] = {key: meta[key] for key in ("variant", "post_crp_sampler", "config",
                                                       "forward_seed")}
    state: dict[str, torch.Tensor] = {}
    lists: dict[str, dict[int, torch.Tensor]] = {key: {} for key in _LIST_KEYS}
    outputs: dict[str, torch.Tensor] = {}
    for key, value in arrays.items():
        head, _, rest = key.partition("/")
        if head == "weights":
            name, kind = rest.rsplit("/", 1)
            if kind == "q":
                scale = np.float32(2.0) ** np.float32(meta["weight_exponents"][name])
                state[name] = torch.from_numpy(value.astype(np.float32) * scale)
            else:
                state[name] = torch.from_numpy(value)
        elif head in lists:
            lists[head][int(rest)] = torch.from_numpy(value)
        elif head == "outputs":
            outputs[rest] = torch.from_numpy(value)
        elif head == "refinement_net_output":
            data[head] = torch.from_numpy(value)
        else:
            data[key] = torch.from_numpy(value)
    for key, items in lists.items():
        data[key] = [items[i] for i in range(len(items))]
    data["state_dict"], data["outputs"] = state, outputs
    return data


def load_golden(golden_dir: Path, name: str, preset: str):
    """A fixture file's data and an eval-mode model of ``preset`` holding its official weights."""
    from deeppruner import DeepPruner, DeepPrunerConfig
    from deeppruner.network.weights import from_official_names

    data = read_fixture(golden_dir / name)
    model = DeepPruner(DeepPrunerConfig.preset(preset)).eval()
    model.load_state_dict(from_official_names(data["state_dict"]), strict=True)
    return data, model


def load_script(relative: str) -> ModuleType:
    """A script of the repository (``benchmarks/x.py``, ``recipes/x.py``) imported as a module,
    with its own folder first on ``sys.path`` while it loads, as when it runs, so that it finds
    its sibling modules (``benchmarks/_args.py``)."""
    path = Path(__file__).resolve().parents[1] / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module


def rel_err(actual: torch.Tensor, expected: torch.Tensor) -> float:
    """Max abs error over max abs value, the fixtures' README criterion."""
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    return ((actual.float() - expected.float()).abs().max() / expected.float().abs().max().clamp_min(1e-12)).item()
