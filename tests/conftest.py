"""Shared test fixtures: small thread count (2-core CI), paths to the reference fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

torch.set_num_threads(2)

# The reference fixtures and the presets they were recorded with (tests/network/test_golden.py).
CASES = [("official_best_kitti_256x512_s0.pt", "best-kitti"),
         ("official_fast_sceneflow_256x512_s0.pt", "fast-sceneflow")]

# bfloat16 convolutions need AVX512-BF16 or AMX; elsewhere --precision bf16 is a clear error.
HAS_BF16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())

GOLDEN_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "golden"


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    """Folder of the official-implementation fixtures (``../shared/golden`` beside the repo)."""
    if not GOLDEN_DIR.is_dir():
        pytest.fail(f"reference fixtures not found at {GOLDEN_DIR}: clone the repo next to shared/")
    return GOLDEN_DIR


def load_golden(golden_dir: Path, name: str, preset: str):
    """A fixture file's data and an eval-mode model of ``preset`` holding its official weights."""
    from deeppruner import DeepPruner, DeepPrunerConfig
    from deeppruner.network.weights import from_official_names

    data = torch.load(golden_dir / name, weights_only=True)
    model = DeepPruner(DeepPrunerConfig.preset(preset)).eval()
    model.load_state_dict(from_official_names(data["state_dict"]), strict=True)
    return data, model


def rel_err(actual: torch.Tensor, expected: torch.Tensor) -> float:
    """Max abs error over max abs value, the fixtures' README criterion."""
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    return ((actual.float() - expected.float()).abs().max() / expected.float().abs().max().clamp_min(1e-12)).item()
