"""PSMNet (deeppruner.network.psmnet) against the official code's output with the released KITTI 2015 weights.

Both files live in tests/fixtures (see PSMNET_LICENSE.txt there for provenance and licence).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deeppruner import DeepPrunerInputError, load_model
from deeppruner.network.psmnet import PSMNET_STAGES, PSMNet, PSMNetConfig
from deeppruner.network.psmnet_weights import from_official_psmnet_names, load_psmnet_weights

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
WEIGHTS = FIXTURES / "psmnet_kitti2015.tar"
GOLDEN = FIXTURES / "psmnet_kitti2015_256x512.npz"
WEIGHTS_SHA256 = "1ef1b757f0ca909c6fae20281dc0283965e8d47e034e47502dcb16f845ad143d"
GOLDEN_SHA256 = "2ce49fce064f8bc2ac39f7780f9dedc3a0fcb672092d09726ef9a2e51793783d"


# bf16 (AMX) vs the official fp32 output, mean |difference| in pixels: measured 0.0104
# (max 1.96) on a Xeon with AMX, 2026-12-15; bound = about 3x that.
BF16_MEAN_BOUND_PX = 0.03


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _relative(actual: np.ndarray, expected: np.ndarray) -> float:
    return float(np.abs(actual - expected).max() / np.abs(expected).max())


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    assert _sha256(GOLDEN) == GOLDEN_SHA256
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def official_state() -> dict[str, torch.Tensor]:
    return torch.load(WEIGHTS, map_location="cpu", weights_only=True)["state_dict"]


@pytest.fixture(scope="module")
def model() -> PSMNet:
    return load_model("psmnet", weights=WEIGHTS)


@pytest.fixture(scope="module")
def output(model, golden):
    with torch.inference_mode():
        return model(torch.from_numpy(golden["left"]), torch.from_numpy(golden["right"]),
                     return_intermediates=True)


def test_weights_file_is_the_released_one():
    assert _sha256(WEIGHTS) == WEIGHTS_SHA256


def test_fixture_meta(golden):
    meta = json.loads(bytes(golden["meta.json"]).decode())
    assert meta["weights"] == "psmnet_kitti2015.tar" and (meta["height"], meta["width"]) == (256, 512)


def test_load_model_dispatch(model):
    assert isinstance(model, PSMNet) and not model.training
    assert model.config.variant == "psmnet" and model.config.max_disp == 192
    assert model.weights_source == str(WEIGHTS)


def test_name_map_uses_every_tensor_once(official_state):
    renamed = from_official_psmnet_names(official_state)
    own = PSMNet().state_dict()
    wanted = {k for k in own if not k.endswith("num_batches_tracked")}
    assert len(renamed) == len(official_state) == len(wanted) == 429
    assert set(renamed) == wanted
    assert all(renamed[k].shape == own[k].shape for k in renamed)


def test_feature_names_pair_by_position(official_state):
    # The README's observation: PSMNet's feature tensors, in order, are ours in order.
    theirs = [k[len("module."):] for k in official_state if k.startswith("module.feature_extraction.")]
    ours = [k for k in PSMNet().state_dict() if k.startswith("feature_extraction.")
            and not k.endswith("num_batches_tracked")]
    renamed = from_official_psmnet_names(official_state)  # keeps the file's order
    assert len(theirs) == len(ours) == 301
    assert [k for k in renamed if k.startswith("feature_extraction.")] == ours


def test_features_equal_official(output, golden):
    features = output.intermediates["features_left"][0].numpy()
    expected = golden["features_left/0"]
    assert features.shape == expected.shape == (1, 32, 64, 128)
    # Bit for bit (0.0) on the AVX-512 Xeons this was first checked on; a CPU whose kernels
    # sum in another order gives rounding only (AVX2-only EPYC: 2.4e-5 max abs, 2e-6 relative).
    assert _relative(features, expected) <= 1e-5


def test_disparity_matches_official(output, golden):
    disparity = output.disparity.numpy()
    expected = golden["outputs/disparity"]
    assert disparity.shape == expected.shape == (1, 256, 512)
    assert _relative(disparity, expected) <= 1e-4


def test_fp32_optimised_matches_official(model, golden):
    from deeppruner.inference.precision import apply_precision

    fast = apply_precision(model, "fp32")
    with torch.inference_mode():
        out = fast(torch.from_numpy(golden["left"]), torch.from_numpy(golden["right"]))
    assert _relative(out.disparity.numpy(), golden["outputs/disparity"]) <= 1e-4


# ------------------------------------------------------------------ strict loading errors

def _save_variant(tmp_path: Path, state: dict[str, torch.Tensor], name: str) -> Path:
    path = tmp_path / name
    torch.save({"state_dict": state}, path)
    return path


def _assert_one_line_error(path: Path, *words: str) -> None:
    with pytest.raises(DeepPrunerInputError) as info:
        load_psmnet_weights(PSMNet(), path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    for word in words:
        assert word in message


def test_missing_tensor_is_refused(tmp_path, official_state):
    state = dict(official_state)
    del state["module.classif3.2.weight"]
    _assert_one_line_error(_save_variant(tmp_path, state, "missing.tar"), "missing", "heads.2.1.weight")


def test_wrong_shape_is_refused(tmp_path, official_state):
    state = dict(official_state)
    state["module.dres0.0.0.weight"] = torch.zeros(32, 65, 3, 3, 3)
    _assert_one_line_error(_save_variant(tmp_path, state, "shape.tar"), "wrong shape", "stem.0.0.weight")


def test_extra_tensor_is_refused(tmp_path, official_state):
    state = dict(official_state)
    state["module.classif4.0.0.weight"] = torch.zeros(1)
    _assert_one_line_error(_save_variant(tmp_path, state, "extra.tar"), "classif4")


def test_non_checkpoint_file_is_refused(tmp_path):
    path = tmp_path / "notes.tar"
    path.write_text("not a checkpoint\n")
    _assert_one_line_error(path)


def test_deeppruner_checkpoint_is_refused(tmp_path):
    from deeppruner import DeepPruner, DeepPrunerConfig

    state = DeepPruner(DeepPrunerConfig.preset("best-kitti")).state_dict()
    _assert_one_line_error(_save_variant(tmp_path, state, "deeppruner.pt"), "do not fit PSMNet")


def test_own_state_dict_round_trips(tmp_path, model):
    path = _save_variant(tmp_path, model.state_dict(), "ours.pt")
    again = PSMNet()
    load_psmnet_weights(again, path)
    for key, value in model.state_dict().items():
        assert torch.equal(again.state_dict()[key], value)


# ------------------------------------------------------------------ predict / CLI glue

def test_predict_pads_and_crops_odd_sizes():
    torch.manual_seed(0)
    net = PSMNet(PSMNetConfig()).eval()
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (257, 263, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    assert net.padded_size(257, 263) == (272, 272)
    disparity, uncertainty = net.predict(left, right)
    assert disparity.shape == uncertainty.shape == (257, 263)
    assert disparity.dtype == uncertainty.dtype == np.float32
    assert np.isfinite(disparity).all() and (uncertainty >= 0).all()
    assert (disparity >= 0).all() and (disparity <= 191).all()
    assert not net.training


def test_forward_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiples of 16"):
        PSMNet().eval()(torch.zeros(1, 3, 256, 264), torch.zeros(1, 3, 256, 264))


def test_cli_resolves_psmnet():
    from deeppruner.inference.loading import resolve_model
    from deeppruner.network.patchmatch import make_patch_match_noise

    assert resolve_model("psmnet") == ("psmnet", None)
    assert resolve_model(str(WEIGHTS)) == ("psmnet", WEIGHTS)
    assert resolve_model(str(WEIGHTS), "psmnet") == ("psmnet", WEIGHTS)
    assert make_patch_match_noise(PSMNetConfig(), 256, 512) == []


def test_training_mode_returns_three_stages():
    torch.manual_seed(0)
    net = PSMNet().train()
    x = torch.randn(2, 3, 256, 256)  # batch 2: the 64-pixel SPP branch pools to 1x1 (BN needs >1 value)
    out = net(x, x.flip(-1))
    assert len(out.stage_disparities) == 3 and out.stage_disparities[-1] is out.disparity
    assert all(d.shape == (2, 256, 256) for d in out.stage_disparities)
    assert out.disparity.requires_grad


def test_stage_hooks_cover_the_forward_pass():
    seen = []
    net = PSMNet().eval()
    import contextlib

    handle = net.register_stage_hook(lambda name: (seen.append(name), contextlib.nullcontext())[1])
    with torch.inference_mode():
        net(torch.zeros(1, 3, 256, 256), torch.zeros(1, 3, 256, 256))
    handle.remove()
    assert tuple(seen) == PSMNET_STAGES


def test_bf16_optimised_is_close_to_official(model, golden):
    from deeppruner.inference.precision import apply_precision

    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        pytest.skip("this CPU has no bfloat16 support")
    fast = apply_precision(model, "bf16")
    with torch.inference_mode():
        out = fast(torch.from_numpy(golden["left"]), torch.from_numpy(golden["right"]))
    diff = np.abs(out.disparity.float().numpy() - golden["outputs/disparity"])
    assert float(diff.mean()) <= BF16_MEAN_BOUND_PX


def test_evaluate_command_scores_psmnet(tmp_path):
    from deeppruner import cli

    out = tmp_path / "report.json"
    code = cli.main(["evaluate", "--dataset", "synthetic", "--count", "1", "--size", "256", "512",
                     "--model", str(WEIGHTS), "--preset", "psmnet", "--quiet", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert report["model"]["weights_source"] == str(WEIGHTS)
    assert report["model"]["precision"] in ("bf16", "fp32")
    assert json.dumps(report).count("epe") >= 1
