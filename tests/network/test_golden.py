"""The model reproduces every tensor recorded from the official implementation (1e-4 relative).

The fixtures (``tests/fixtures``, 256x320) record the matching-level features only; the
refinement-level ones are covered by the refinement output.
"""

from __future__ import annotations

import pytest
import torch

from conftest import CASES, load_golden, rel_err
from deeppruner import DeepPrunerConfig
from deeppruner.network.model import load_model

TOL = 1e-4


@pytest.fixture(scope="module", params=CASES, ids=[c[1] for c in CASES])
def run(request, golden_dir):
    name, preset = request.param
    data, model = load_golden(golden_dir, name, preset)
    with torch.no_grad():
        out = model(data["left"], data["right"], patch_match_noise=data["patch_match_noise"],
                    return_intermediates=True)
    return data, out, preset


def test_fixture_config_matches_preset(run):
    data, _, preset = run
    cfg = DeepPrunerConfig.preset(preset)
    fc = data["config"]
    assert data["variant"] == cfg.variant and data["post_crp_sampler"] == cfg.post_crp_sampler
    assert fc["cost_aggregator_scale"] == cfg.scale and fc["max_disp"] == cfg.max_disp
    assert fc["patch_match_sample_count"] == cfg.patch_match.sample_count
    assert fc["patch_match_iteration_count"] == cfg.patch_match.iteration_count
    assert fc["post_crp_sample_count"] == cfg.post_crp_sample_count
    assert fc["feature_extractor_refinement_level_outplanes"] == cfg.refinement_planes[0]


@pytest.mark.parametrize("key", ["features_left", "features_right", "patch_match_outputs",
                                 "min_disparity_predictor_output", "max_disparity_predictor_output",
                                 "cost_aggregator_output"])
def test_intermediate_tensors(run, key):
    data, out, _ = run
    ours, ref = out.intermediates[key], data[key]
    if key.startswith("features_"):
        assert len(ref) == 1  # matching level only
        ours = ours[:1]
    assert len(ours) == len(ref) > 0
    for a, b in zip(ours, ref):
        assert rel_err(a, b) < TOL


def test_refinement_output(run):
    data, out, _ = run
    assert rel_err(out.intermediates["refinement_net_output"], data["refinement_net_output"]) < TOL


def test_final_outputs(run):
    data, out, preset = run
    ours = {"refined_disparity": out.refined_disparity, "ca_disparity": out.ca_disparity,
            "min_disparity": out.min_disparity, "max_disparity": out.max_disparity}
    if preset.startswith("fast"):
        ours["refined_disparity_1"] = out.disparity
    else:
        assert out.disparity is out.refined_disparity
    assert set(ours) == set(data["outputs"])
    for key, ref in data["outputs"].items():
        assert rel_err(ours[key], ref) < TOL, key


def test_official_checkpoint_file_loads(run, tmp_path):
    """A released-style checkpoint ({'state_dict'} with module. prefixes, extra keys) loads via load_model."""
    data, out, preset = run
    ckpt = {"epoch": 1040, "train_loss": 0.1,
            "state_dict": {f"module.{k}": v for k, v in data["state_dict"].items()}}
    path = tmp_path / "released.tar"
    torch.save(ckpt, path)
    model = load_model(preset, weights=path)
    assert not model.training
    with torch.no_grad():
        again = model(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
    assert rel_err(again.disparity, out.disparity) == 0.0
