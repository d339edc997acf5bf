"""Model behaviour beyond the fixtures: presets, ablations, predict(), gradients, losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner import PRESETS, DeepPruner, DeepPrunerConfig
from deeppruner.network.model import load_model
from deeppruner.network.losses import LOSSES, compute_loss, lower_bound_loss, smooth_l1, upper_bound_loss
from deeppruner.network.pruning import stretch_range, uniform_samples, with_range_ends


def _inputs(h: int = 256, w: int = 256, b: int = 1, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    left = torch.randn(b, 3, h, w, generator=g)
    right = torch.roll(left, shifts=-4, dims=3) + 0.05 * torch.randn(b, 3, h, w, generator=g)
    return left, right


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_shapes_finite_and_stretched_bounds(preset):
    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset(preset)).eval()
    left, right = _inputs()
    with torch.no_grad():
        out = model(left, right, return_intermediates=True)
    for name in ("disparity", "refined_disparity", "ca_disparity", "min_disparity", "max_disparity"):
        t = getattr(out, name)
        assert t.shape == (1, 256, 256), name
        assert torch.isfinite(t).all(), name
    assert (out.disparity >= 0).all()
    cfg = model.config
    low, high = out.intermediates["min_disparity_predictor_output"][0], out.intermediates["max_disparity_predictor_output"][0]
    s_low, s_high = stretch_range(low, high, cfg.post_crp_sample_count, cfg.level_max_disp)
    assert (s_low <= s_high).all()
    assert (s_low >= 0).all() and (s_high <= cfg.level_max_disp).all()
    # Stretched ranges span at least the sample count wherever the clamp allows it.
    free = (s_low > 0) & (s_high < cfg.level_max_disp)
    assert ((s_high - s_low)[free] >= cfg.post_crp_sample_count - 1e-4).all()
    pm = out.intermediates["patch_match_outputs"]
    assert len(pm) == (2 if preset.endswith("sceneflow") else 1)


def test_stretch_range_examples():
    low = torch.tensor([[[[10.0]]], [[[0.5]]], [[[44.0]]], [[[5.0]]]])
    high = torch.tensor([[[[12.0]]], [[[1.0]]], [[[47.9]]], [[[30.0]]]])
    s_low, s_high = stretch_range(low, high, 7, 48)
    # (10, 12): missing 5 -> low 7.5, high = 12 + (7 - 12 + 7.5) = 14.5
    assert s_low.flatten().tolist()[0] == pytest.approx(7.5) and s_high.flatten().tolist()[0] == pytest.approx(14.5)
    # Clamped at zero: low 0, then high = 1 + (7 - 1 + 0) = 7
    assert s_low.flatten().tolist()[1] == 0.0 and s_high.flatten().tolist()[1] == pytest.approx(7.0)
    # Clamped at the top
    assert s_high.flatten().tolist()[2] == 48.0
    # Wide ranges are kept; swapped bounds are ordered
    s_low2, s_high2 = stretch_range(high[3:], low[3:], 7, 48)
    assert (s_low2.item(), s_high2.item()) == (5.0, 30.0)


def test_uniform_samples_and_range_ends():
    low, high = torch.full((1, 1, 1, 1), 2.5), torch.full((1, 1, 1, 1), 10.5)
    s = uniform_samples(low, high, 7)
    assert s.flatten().tolist() == pytest.approx([3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5])
    ends = with_range_ends(s, low, high)
    assert ends.dtype == torch.int64
    assert ends.flatten().tolist() == [2, 3, 4, 5, 6, 7, 8, 9, 11]


@pytest.mark.parametrize("change", [{"use_crp": False}, {"use_refinement": False},
                                    {"use_crp": False, "use_refinement": False}])
def test_ablations_run(change):
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti").replace(**change)).eval()
    left, right = _inputs()
    with torch.no_grad():
        out = model(left, right)
    assert out.disparity.shape == (1, 256, 256) and torch.isfinite(out.disparity).all()
    if not change.get("use_refinement", True):
        assert torch.equal(out.disparity, out.ca_disparity)


def test_bad_sizes_and_noise_rejected():
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    with pytest.raises(ValueError, match="multiples of 64"):
        model(*_inputs(256, 288))
    with pytest.raises(ValueError, match="at least 256"):
        model(*_inputs(192, 256))
    with pytest.raises(ValueError, match="noise"):
        model(*_inputs(), patch_match_noise=[torch.rand(1, 12, 32, 32), torch.rand(1, 7, 32, 32)])
    with pytest.raises(ValueError, match="shape"):
        model(*_inputs(), patch_match_noise=[torch.rand(1, 12, 16, 16)])


def test_injected_noise_makes_forward_deterministic():
    model = DeepPruner(DeepPrunerConfig.preset("fast-sceneflow")).eval()
    left, right = _inputs()
    noise = [torch.rand(1, 12, 32, 32), torch.rand(1, 7, 32, 32)]
    with torch.no_grad():
        a = model(left, right, patch_match_noise=noise).disparity
        torch.manual_seed(123)
        b = model(left, right, patch_match_noise=noise).disparity
    assert torch.equal(a, b)


@pytest.mark.parametrize("size", [(100, 100), (260, 300), (257, 513)])
def test_predict_pads_and_crops_any_size(size):
    h, w = size
    model = load_model("best-kitti", weights="random")
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    disparity, uncertainty = model.predict(left, right)
    assert disparity.shape == (h, w) and uncertainty.shape == (h, w)
    assert disparity.dtype == np.float32 and uncertainty.dtype == np.float32
    assert np.isfinite(disparity).all() and (uncertainty >= 0).all()
    assert not model.training


def test_predict_crop_matches_padded_forward():
    """predict() on a padded-size image equals the forward pass on the normalised tensors."""
    torch.manual_seed(0)
    model = load_model("fast-kitti")
    rng = np.random.default_rng(1)
    left = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
    right = np.roll(left, -2, axis=1)
    noise = [torch.rand(1, 12, 32, 32)]
    disparity, _ = model.predict(left, right, patch_match_noise=noise)
    with torch.no_grad():
        ref = model(model.prepare(left), model.prepare(right), patch_match_noise=noise).disparity[0].numpy()
    np.testing.assert_allclose(disparity, ref, rtol=0, atol=1e-5)


def test_predict_rejects_mismatched_sizes():
    model = load_model("fast-kitti")
    with pytest.raises(ValueError, match=r"differ in size: \(64, 64\) vs \(64, 65\)"):
        model.predict(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 65, 3), np.uint8))


@pytest.mark.parametrize("loss_name", sorted(LOSSES))
@pytest.mark.parametrize("preset", ["best-sceneflow", "fast-kitti"])
def test_every_parameter_gets_a_gradient(loss_name, preset):
    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset(preset)).train()
    # Batch 2: at 256x256 the coarsest SPP cell is 1x1, and train-mode batch norm needs > 1 value.
    left, right = _inputs(b=2, seed=3)
    target = torch.rand(2, 256, 256) * 40 + 1
    out = model(left, right)
    total, terms = compute_loss(loss_name, out, target)
    assert torch.isfinite(total)
    total.backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not no_grad, no_grad[:5]


def test_loss_shapes_match_paper():
    x = torch.tensor([-2.0, -0.5, 0.5, 2.0])
    assert smooth_l1(x).tolist() == pytest.approx([1.5, 0.125, 0.125, 1.5])
    lam = 0.315
    # Lower bound above the truth (x > 0) is penalised more than below it.
    assert lower_bound_loss(x, lam).tolist() == pytest.approx([lam * 1.5, lam * 0.125, (1 - lam) * 0.125, (1 - lam) * 1.5])
    assert upper_bound_loss(x, lam).tolist() == pytest.approx([(1 - lam) * 1.5, (1 - lam) * 0.125, lam * 0.125, lam * 1.5])


def test_loss_masks_and_rejects_empty():
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    with torch.no_grad():
        out = model(*_inputs())
    target = torch.zeros(1, 256, 256)
    with pytest.raises(ValueError, match="no ground-truth pixel"):
        compute_loss("paper", out, target)
    target[0, :10, :10] = 5.0
    target[0, 10:20, :10] = 500.0  # beyond max_disp: ignored
    total, terms = compute_loss("paper", out, target)
    mask = target == 5.0
    expected_ca = smooth_l1(out.ca_disparity[mask] - 5.0).mean()
    assert terms["ca"].item() == pytest.approx(expected_ca.item())
    with pytest.raises(ValueError, match="unknown loss"):
        compute_loss("nope", out, target)


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset"):
        DeepPrunerConfig.preset("medium-kitti")


def test_config_roundtrip():
    cfg = DeepPrunerConfig.preset("best-sceneflow").replace(use_refinement=False)
    assert DeepPrunerConfig.from_dict(cfg.to_dict()) == cfg


def test_padded_size_rounds_up_to_the_multiple_and_the_minimum():
    fast, best = DeepPrunerConfig.preset("fast-kitti"), DeepPrunerConfig.preset("best-kitti")
    assert fast.padded_size(375, 1242) == (384, 1280)
    assert best.padded_size(375, 1242) == (384, 1248)
    assert fast.padded_size(100, 100) == (256, 256)
    assert best.padded_size(257, 288) == (288, 288)
    assert DeepPruner(best).padded_size(257, 288) == (288, 288)  # the model asks its config


def test_predict_pads_top_right_and_crops_bottom_left(monkeypatch):
    """A stand-in forward reveals where predict() puts the image and where it crops from.

    The stand-in returns the padded left image's first channel as the disparity and its
    second and third as the upper and lower bounds, so the crop must give back exactly the
    normalised input (and the uncertainty |upper - lower|); the
    padding it sees must be zeros above and to the right of the image.
    """
    from deeppruner.network.model import DeepPrunerOutput

    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti"))
    h, w = 100, 130
    rng = np.random.default_rng(5)
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    seen = {}

    def fake_forward(left_t, right_t, patch_match_noise=None, return_intermediates=False):
        seen["left"] = left_t.clone()
        zero = torch.zeros_like(left_t[:, 0])
        return DeepPrunerOutput(disparity=left_t[:, 0], refined_disparity=left_t[:, 0], ca_disparity=zero,
                                min_disparity=left_t[:, 2], max_disparity=left_t[:, 1])

    monkeypatch.setattr(model, "forward", fake_forward)
    disparity, uncertainty = model.predict(left, left)
    normalised = model.prepare(left)[0]
    padded = seen["left"][0]
    assert padded.shape == (3, 256, 256)
    ph = padded.shape[1]
    assert torch.equal(padded[:, ph - h:, :w], normalised)
    assert not padded[:, :ph - h].any() and not padded[:, :, w:].any()
    np.testing.assert_array_equal(disparity, normalised[0].numpy())
    np.testing.assert_array_equal(uncertainty, (normalised[1] - normalised[2]).abs().numpy())


def test_predict_of_an_odd_size_equals_the_network_on_the_padded_image():
    """The real network on a hand-padded image (zeros top and right, as the README says)."""
    torch.manual_seed(0)
    model = load_model("fast-kitti")
    rng = np.random.default_rng(2)
    h, w = 200, 230
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    noise = [torch.rand(1, 12, 32, 32)]
    disparity, uncertainty = model.predict(left, right, patch_match_noise=noise)
    canvas = [torch.zeros(1, 3, 256, 256) for _ in range(2)]
    for c, img in zip(canvas, (left, right)):
        c[:, :, 256 - h:, :w] = model.prepare(img)
    with torch.no_grad():
        out = model(*canvas, patch_match_noise=noise)
    np.testing.assert_allclose(disparity, out.disparity[0, 256 - h:, :w].numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(uncertainty, out.uncertainty[0, 256 - h:, :w].numpy(), rtol=0, atol=1e-5)
    assert np.abs(disparity - out.disparity[0, :h, 256 - w:].numpy()).max() > 1e-3  # the crop corner matters


def test_refinement_free_loss_counts_the_aggregation_map_once():
    """use_refinement=False: the final map is the aggregation map, weighted 1, not 2."""
    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti").replace(use_refinement=False)).eval()
    with torch.no_grad():
        out = model(*_inputs())
    target = torch.full((1, 256, 256), 5.0)
    mask = target > 0
    ca = smooth_l1(out.ca_disparity[mask] - 5.0).mean()
    bounds = lower_bound_loss(out.min_disparity[mask] - 5.0).mean() + upper_bound_loss(out.max_disparity[mask] - 5.0).mean()
    total, terms = compute_loss("paper", out, target)
    assert total.item() == pytest.approx((ca + 2.4 * bounds).item(), rel=1e-6)
    assert set(terms) == {"ca", "lower", "upper"}
    total_q, terms_q = compute_loss("quantile", out, target)
    assert "refined" not in terms_q and "refined_final" not in terms_q


def test_zero_loss_gives_every_parameter_a_gradient():
    """A batch without valid pixels still touches every parameter (DDP ranks must agree)."""
    from deeppruner.network.losses import zero_loss

    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset("best-sceneflow")).train()
    out = model(*_inputs(b=2, seed=3))
    zero = zero_loss(out)
    assert zero.item() == 0.0
    zero.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing, missing[:5]
    assert all(not torch.any(p.grad != 0) for p in model.parameters())
    # The old zero (final map only) missed parameters: the check above can fail.
    model.zero_grad(set_to_none=True)
    (model(*_inputs(b=2, seed=3)).disparity.sum() * 0.0).backward()
    assert any(p.grad is None for p in model.parameters())


def test_preset_without_shipped_weights_is_refused(monkeypatch):
    """The refusal is derived from DEFAULT_WEIGHTS: a preset is refused iff no file ships for it."""
    from deeppruner import DeepPrunerInputError
    from deeppruner.network import model as model_module

    with pytest.raises(DeepPrunerInputError, match=r"fast-sceneflow: no trained weights ship") as info:
        load_model("fast-sceneflow")
    assert "weights='random'" in str(info.value) and "\n" not in str(info.value)
    # A preset in the table whose file is not installed is refused too ...
    monkeypatch.setitem(model_module.DEFAULT_WEIGHTS, "fast-sceneflow", "not_installed.pt")
    with pytest.raises(DeepPrunerInputError, match="no trained weights ship"):
        load_model("fast-sceneflow")
    # ... and one whose file is installed loads it (here: the fast-kitti file under a new name).
    shipped = model_module.default_weights_path("fast-kitti")
    monkeypatch.setattr(model_module, "default_weights_path",
                        lambda preset: shipped if preset in ("fast-kitti", "best-kitti") else None)
    assert load_model("fast-kitti").weights_source == str(shipped)


def test_random_weights_only_on_request_and_seeded():
    a = load_model("fast-sceneflow", weights="random")
    torch.manual_seed(123)  # the global generator does not matter
    b = load_model("fast-sceneflow", weights="random")
    assert a.weights_source == "random initialisation"
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(x, y), name


def test_predict_is_reproducible_and_equals_the_command_line_noise():
    """model.predict(left, right) twice gives one map; equal to TorchPredictor (the CLI) per seed."""
    from deeppruner.inference.predictor import TorchPredictor
    from deeppruner.network.patchmatch import make_patch_match_noise

    model = load_model("fast-sceneflow", weights="random")
    rng = np.random.default_rng(2)
    left = rng.integers(0, 256, (120, 200, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    first, _ = model.predict(left, right)
    torch.manual_seed(7)  # would change the noise if it came from the global generator
    second, _ = model.predict(left, right)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, TorchPredictor(model).predict(left, right, seed=0)[0])
    seeded, _ = model.predict(left, right, seed=3)
    np.testing.assert_array_equal(seeded, TorchPredictor(model).predict(left, right, seed=3)[0])
    noise = make_patch_match_noise(model.config, 256, 256, 3)
    np.testing.assert_array_equal(seeded, model.predict(left, right, patch_match_noise=noise)[0])
    assert not np.array_equal(first, seeded)


def test_checkpoint_restores_its_full_network_config(tmp_path):
    """Saved max_disp / iteration_count / temperature come back (they were reset to 192 / 2 / 7.0)."""
    from deeppruner import DeepPrunerInputError, PatchMatchConfig
    from deeppruner.inference.loading import load_predictor, resolve_model
    from deeppruner.network.weights import save_weights

    config = DeepPrunerConfig.preset("fast-kitti").replace(
        max_disp=96, patch_match=PatchMatchConfig(iteration_count=4, temperature=3.0))
    path = tmp_path / "renamed.pt"
    save_weights(DeepPruner(config), path)
    assert load_model(None, path).config == config
    assert load_model("fast-kitti", path).config == config
    assert load_predictor(str(path)).config.max_disp == 96
    assert resolve_model(str(path)) == (None, path)
    with pytest.raises(DeepPrunerInputError, match="not preset fast-sceneflow"):
        load_model("fast-sceneflow", path)


def test_official_checkpoint_needs_a_name_or_preset_that_says_its_sampler(tmp_path):
    from deeppruner import DeepPrunerInputError
    from deeppruner.inference.loading import resolve_model

    state = {f"module.{k}": v for k, v in DeepPruner(DeepPrunerConfig.preset("best-kitti")).state_dict().items()}
    renamed = tmp_path / "model_final.tar"
    torch.save({"state_dict": state, "epoch": 3}, renamed)
    with pytest.raises(DeepPrunerInputError, match=r"model_final\.tar: official checkpoint whose file name "
                       r"does not say kitti or sceneflow.*--preset best-kitti or --preset best-sceneflow"):
        resolve_model(str(renamed))
    assert resolve_model(str(renamed), "best-sceneflow") == ("best-sceneflow", renamed)
    named = tmp_path / "DeepPruner-best-kitti.tar"
    renamed.rename(named)
    assert resolve_model(str(named)) == ("best-kitti", named)
    with pytest.raises(DeepPrunerInputError, match="needs a preset|name its preset"):
        load_model(None, named)


def test_model_and_preset_options_must_agree():
    from deeppruner import DeepPrunerInputError
    from deeppruner.inference.loading import resolve_model

    with pytest.raises(DeepPrunerInputError, match="--model fast-kitti and --preset best-kitti name two"):
        resolve_model("fast-kitti", "best-kitti")
    assert resolve_model(None, "best-kitti") == ("best-kitti", None)
    assert resolve_model("best-kitti", None, random_weights=True) == ("best-kitti", "random")


def test_to_full_resolution_doubles_until_the_width_on_non_square_maps():
    """Repeated x2 steps until the *width* is reached (a 1x4-aspect map, as the tests' 256x256 are square)."""
    from deeppruner.network.refinement import upsample_disparity

    coarse = torch.arange(32, dtype=torch.float32).view(1, 1, 4, 8)
    full = DeepPruner._to_full_resolution(coarse, 32)
    assert full.shape == (1, 1, 16, 32)
    torch.testing.assert_close(full, upsample_disparity(upsample_disparity(coarse, 2), 2), rtol=0, atol=0)
    assert DeepPruner._to_full_resolution(coarse, 8) is coarse  # already there: untouched


def test_predict_noise_comes_from_the_seed_unless_given(monkeypatch):
    """A stand-in forward records the PatchMatch noise predict() passes: seed 0 by default."""
    from deeppruner.network.model import DeepPrunerOutput
    from deeppruner.network.patchmatch import make_patch_match_noise

    model = DeepPruner(DeepPrunerConfig.preset("fast-sceneflow"))
    seen = []

    def fake_forward(left_t, right_t, patch_match_noise=None, return_intermediates=False):
        seen.append(patch_match_noise)
        zero = torch.zeros_like(left_t[:, 0])
        return DeepPrunerOutput(zero, zero, zero, zero, zero)

    monkeypatch.setattr(model, "forward", fake_forward)
    image = np.zeros((100, 130, 3), np.uint8)
    model.predict(image, image)
    model.predict(image, image, seed=3)
    model.predict(image, image, seed=None)
    given = [torch.rand(1, 12, 32, 32), torch.rand(1, 7, 32, 32)]
    model.predict(image, image, patch_match_noise=given, seed=5)
    for got, seed in zip(seen[:2], (0, 3)):
        expected = make_patch_match_noise(model.config, 256, 256, seed)
        assert len(got) == len(expected) == 2
        for g, e in zip(got, expected):
            assert torch.equal(g, e)
    assert seen[2] is None  # seed=None: the network draws from torch's generator
    assert seen[3] is given


def test_forward_and_prepare_refuse_what_is_not_rgb():
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    left = torch.zeros(1, 3, 256, 256)
    for a, b in ((torch.zeros(1, 1, 256, 256),) * 2, (left[0], left[0]), (left, torch.zeros(1, 3, 256, 320))):
        with pytest.raises(ValueError, match=r"left and right must both be \(B, 3, H, W\) of one shape"):
            model(a, b)
    for image in (np.zeros((8, 8, 3), np.float32), np.zeros((8, 8), np.uint8), np.zeros((8, 8, 4), np.uint8)):
        with pytest.raises(ValueError, match="expected an HxWx3 uint8 RGB image"):
            model.prepare(image)
    assert model.prepare(np.zeros((8, 9, 3), np.uint8)).shape == (1, 3, 8, 9)


def test_weights_sha256_hashes_the_file_behind_a_preset_or_a_path(tmp_path):
    import hashlib

    from deeppruner import DeepPrunerInputError
    from deeppruner.network.model import default_weights_path, weights_sha256

    embedded = default_weights_path("fast-kitti")
    assert weights_sha256("fast-kitti") == hashlib.sha256(embedded.read_bytes()).hexdigest()
    (tmp_path / "w.pt").write_bytes(b"weights")
    assert weights_sha256(tmp_path / "w.pt") == weights_sha256(str(tmp_path / "w.pt")) == \
        hashlib.sha256(b"weights").hexdigest()
    with pytest.raises(DeepPrunerInputError, match=r"nope.pt: cannot read the weights \(No such file"):
        weights_sha256(tmp_path / "nope.pt")
