"""The model reproduces every tensor recorded from the official implementation (1e-4 relative).

The fixtures (``tests/fixtures``, 256x320) record the matching-level features only; the
refinement-level ones are covered by the refinement output.

Each stage is checked from the *recorded* inputs of that stage (PatchMatch from the recorded
features, the confidence range predictor from the recorded PatchMatch particles, aggregation
from the recorded bounds, refinement from the recorded aggregation output).  That judges every
stage's semantics on any CPU.  The whole forward pass is checked too, but it cannot always be
held to 1e-4: the network truncates its PatchMatch particles to whole pixels, and a particle
within rounding of an integer truncates the other way when a CPU's float kernels sum in another
order.  On an AVX2-only CPU 2 of the best-kitti fixture's 71,680 samples flip, and the 3D
hourglasses spread those two pixels to 8 % of the output by over 1 px; on the AVX-512 machines
the fixtures' numbers were first matched on, none flip.  So the end-to-end test asserts 1e-4
where no sample flips and, where some do, that the flips are rare and the particles themselves
agree to rounding.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

from conftest import CASES, load_golden, rel_err
from deeppruner import DeepPrunerConfig
from deeppruner.network.model import DeepPruner, load_model
from deeppruner.network.pruning import stretch_range, uniform_samples, with_range_ends
from deeppruner.network.refinement import upsample_disparity

TOL = 1e-4
MAX_FLIP_SHARE = 1e-3  # of the first PatchMatch's integer samples, for the end-to-end run

INTERMEDIATE_KEYS = ["features_left", "features_right", "patch_match_outputs",
                     "min_disparity_predictor_output", "max_disparity_predictor_output",
                     "cost_aggregator_output"]


def _stagewise(model: DeepPruner, data: dict[str, Any]) -> dict[str, Any]:
    """Every recorded tensor, each stage computed from the recorded outputs of the stage before.

    Mirrors :meth:`DeepPruner.forward` stage by stage; only the inputs differ.
    """
    cfg = model.config
    left, right = data["features_left"][0], data["features_right"][0]
    noise, particles = data["patch_match_noise"], data["patch_match_outputs"]
    ours: dict[str, Any] = {}
    features = model.feature_extraction(torch.cat((data["left"], data["right"]), dim=0))
    ours["features_left"] = [features[0][:1]]
    ours["features_right"] = [features[0][1:]]

    full_low = torch.zeros_like(left[:, :1])
    full_high = full_low + cfg.level_max_disp
    ours["patch_match_outputs"] = [model._patch_match(left, right, full_low, full_high,
                                                      cfg.patch_match.sample_count, noise[0], None)]
    samples = with_range_ends(particles[0], full_low, full_high)
    volume = model._cost_volume(left, right, samples)
    (_, _, raw_low, low_logits), (_, _, raw_high, high_logits) = model.range_predictor(
        volume, samples.to(volume.dtype))
    ours["min_disparity_predictor_output"] = [raw_low, low_logits]
    ours["max_disparity_predictor_output"] = [raw_high, high_logits]

    heads = model.range_predictor
    rec_low, rec_low_logits = data["min_disparity_predictor_output"]
    rec_high, rec_high_logits = data["max_disparity_predictor_output"]
    low, high = heads.lower.bound_conv(rec_low), heads.upper.bound_conv(rec_high)
    extras = (heads.lower.feature_conv(rec_low_logits), heads.upper.feature_conv(rec_high_logits))
    count = cfg.post_crp_sample_count
    s_low, s_high = stretch_range(low, high, count, cfg.level_max_disp)
    if cfg.post_crp_sampler == "patch_match":
        ours["patch_match_outputs"].append(model._patch_match(left, right, s_low, s_high, count,
                                                              noise[1], None))
        post = particles[1]
    else:
        post = uniform_samples(s_low, s_high, count)
    samples = with_range_ends(post, s_low, s_high)
    volume = model._cost_volume(left, right, samples, *extras)
    ours["cost_aggregator_output"] = list(model.aggregation(volume, samples))

    assert model.refinement is not None  # both fixture presets refine
    rec_ca, rec_ca_logits = data["cost_aggregator_output"]
    coarse, stages = model.refinement(rec_ca, rec_ca_logits, [f[:1] for f in features[1:]])
    ours["refinement_net_output"] = stages[0]
    refined = [model._to_full_resolution(s, data["left"].shape[-1]) for s in stages]
    ours["outputs"] = {"refined_disparity": refined[0].squeeze(1),
                       "ca_disparity": upsample_disparity(coarse, cfg.scale // 2).squeeze(1),
                       "min_disparity": upsample_disparity(low, cfg.scale).squeeze(1),
                       "max_disparity": upsample_disparity(high, cfg.scale).squeeze(1)}
    if len(refined) > 1:
        ours["outputs"]["refined_disparity_1"] = refined[-1].squeeze(1)
    return ours


@pytest.fixture(scope="module", params=CASES, ids=[c[1] for c in CASES])
def run(request, golden_dir):
    name, preset = request.param
    data, model = load_golden(golden_dir, name, preset)
    with torch.no_grad():
        out = model(data["left"], data["right"], patch_match_noise=data["patch_match_noise"],
                    return_intermediates=True)
        stagewise = _stagewise(model, data)
    return data, out, stagewise, preset


def test_fixture_config_matches_preset(run):
    data, _, _, preset = run
    cfg = DeepPrunerConfig.preset(preset)
    fc = data["config"]
    assert data["variant"] == cfg.variant and data["post_crp_sampler"] == cfg.post_crp_sampler
    assert fc["cost_aggregator_scale"] == cfg.scale and fc["max_disp"] == cfg.max_disp
    assert fc["patch_match_sample_count"] == cfg.patch_match.sample_count
    assert fc["patch_match_iteration_count"] == cfg.patch_match.iteration_count
    assert fc["post_crp_sample_count"] == cfg.post_crp_sample_count
    assert fc["feature_extractor_refinement_level_outplanes"] == cfg.refinement_planes[0]


@pytest.mark.parametrize("key", INTERMEDIATE_KEYS)
def test_intermediate_tensors(run, key):
    data, _, stagewise, _ = run
    ours, ref = stagewise[key], data[key]
    if key.startswith("features_"):
        assert len(ref) == 1  # matching level only
    assert len(ours) == len(ref) > 0
    for a, b in zip(ours, ref):
        assert rel_err(a, b) < TOL


def test_refinement_output(run):
    data, _, stagewise, _ = run
    assert rel_err(stagewise["refinement_net_output"], data["refinement_net_output"]) < TOL


def test_final_outputs(run):
    data, out, stagewise, preset = run
    assert set(stagewise["outputs"]) == set(data["outputs"])
    for key, ref in data["outputs"].items():
        assert rel_err(stagewise["outputs"][key], ref) < TOL, key
    # The forward pass names its outputs as the stage-wise mirror does.
    if preset.startswith("fast"):
        assert out.disparity is not out.refined_disparity
    else:
        assert out.disparity is out.refined_disparity


def test_end_to_end(run):
    """The whole forward pass from the images: 1e-4 everywhere unless a particle truncates the
    other way (see the module docstring); then the flips must be rare and rounding-sized."""
    data, out, _, preset = run
    inter = out.intermediates
    for key in ("features_left", "features_right"):
        assert rel_err(inter[key][0], data[key][0]) < TOL, key
    first, recorded = inter["patch_match_outputs"][0], data["patch_match_outputs"][0]
    assert rel_err(first, recorded) < TOL
    # Particles whose whole-pixel truncation differs from the recording's.
    flipped = first.long() != recorded.long()
    assert flipped.float().mean().item() <= MAX_FLIP_SHARE
    if flipped.any():
        # A flipped particle lies within rounding of an integer on one side or the other.
        assert (first[flipped] - first[flipped].round()).abs().max() < 1e-3
        return
    for key in INTERMEDIATE_KEYS[2:]:
        for a, b in zip(inter[key], data[key]):
            assert rel_err(a, b) < TOL, key
    assert rel_err(inter["refinement_net_output"], data["refinement_net_output"]) < TOL
    ours = {"refined_disparity": out.refined_disparity, "ca_disparity": out.ca_disparity,
            "min_disparity": out.min_disparity, "max_disparity": out.max_disparity}
    if preset.startswith("fast"):
        ours["refined_disparity_1"] = out.disparity
    assert set(ours) == set(data["outputs"])
    for key, ref in data["outputs"].items():
        assert rel_err(ours[key], ref) < TOL, key


def test_official_checkpoint_file_loads(run, tmp_path):
    """A released-style checkpoint ({'state_dict'} with module. prefixes, extra keys) loads via load_model."""
    data, out, _, preset = run
    ckpt = {"epoch": 1040, "train_loss": 0.1,
            "state_dict": {f"module.{k}": v for k, v in data["state_dict"].items()}}
    path = tmp_path / "released.tar"
    torch.save(ckpt, path)
    model = load_model(preset, weights=path)
    assert not model.training
    with torch.no_grad():
        again = model(data["left"], data["right"], patch_match_noise=data["patch_match_noise"])
    assert rel_err(again.disparity, out.disparity) == 0.0
