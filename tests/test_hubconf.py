"""``hubconf.py``: torch.hub.load(repo, "deeppruner", source="local") gives a ready model."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import deeppruner

REPO = Path(__file__).resolve().parents[1]


def test_hubconf_declares_its_dependencies():
    text = (REPO / "hubconf.py").read_text()
    assert 'dependencies = ["torch", "numpy"]' in text


def test_hub_load_gives_the_embedded_model_in_eval_mode():
    model = torch.hub.load(str(REPO), "deeppruner", preset="fast-kitti", source="local")
    reference = deeppruner.load_model("fast-kitti")
    assert isinstance(model, torch.nn.Module) and type(model).__name__ == "DeepPruner"
    assert not model.training and model.config == reference.config
    assert model.weights_source == reference.weights_source != "random initialisation"
    state, expected = model.state_dict(), reference.state_dict()
    assert state.keys() == expected.keys() and all(torch.equal(state[k], expected[k]) for k in state)


def test_hub_load_other_preset_and_checkpoint(tmp_path):
    from deeppruner.network.weights import save_weights

    torch.manual_seed(4)
    source = deeppruner.load_model("best-sceneflow", weights="random")
    path = tmp_path / "best.pt"
    save_weights(source, path)
    model = torch.hub.load(str(REPO), "deeppruner", preset="best-sceneflow", weights=str(path), source="local")
    assert model.config.variant == "best" and model.config.post_crp_sampler == "patch_match"
    assert not model.training
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), source.state_dict().values()))
    with pytest.raises(deeppruner.DeepPrunerInputError, match="unknown preset 'nope'"):
        torch.hub.load(str(REPO), "deeppruner", preset="nope", source="local")
