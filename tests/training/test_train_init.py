"""PSMNet feature initialisation, frozen features and bfloat16 CPU training."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from deeppruner import DeepPruner, DeepPrunerConfig
from deeppruner.errors import DeepPrunerInputError
from deeppruner.network.losses import compute_loss
from deeppruner.network.patchmatch import make_patch_match_noise
from deeppruner.network.weights import load_psmnet_features
from deeppruner.training.config import TrainConfig
from deeppruner.training.trainer import Trainer, train

BF16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def _psmnet_style_checkpoint(model: DeepPruner, path: Path) -> dict[str, torch.Tensor]:
    """Save ``model``'s features as PSMNet names them: ``module.`` prefix, other Sequential
    indices (PSMNet counts its ReLU modules), no ``num_batches_tracked``."""
    state = {}
    for key, value in model.feature_extraction.state_dict().items():
        if key.endswith("num_batches_tracked"):
            continue
        # Shift every Sequential index so that names no longer agree, only the order does.
        renamed = re.sub(r"\.(\d+)\.", lambda m: f".{2 * int(m.group(1))}.", key)
        state["module.feature_extraction." + renamed] = value.clone()
    state["module.dres0.0.0.weight"] = torch.zeros(32, 64, 3, 3, 3)  # other PSMNet parts are ignored
    torch.save({"state_dict": state}, path)
    return state


def test_psmnet_features_load_by_position_into_best(tmp_path: Path) -> None:
    torch.manual_seed(0)
    source = DeepPruner(DeepPrunerConfig.preset("best-kitti"))
    with torch.no_grad():
        for p in source.feature_extraction.parameters():
            p.add_(torch.randn_like(p))
    path = tmp_path / "psmnet.tar"
    _psmnet_style_checkpoint(source, path)
    torch.manual_seed(1)
    target = DeepPruner(DeepPrunerConfig.preset("best-kitti"))
    torch.manual_seed(1)
    fresh = DeepPruner(DeepPrunerConfig.preset("best-kitti")).state_dict()
    count = load_psmnet_features(target, path)
    ours = {k: v for k, v in source.feature_extraction.state_dict().items() if not k.endswith("num_batches_tracked")}
    assert count == len(ours)
    loaded = target.feature_extraction.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in ours.items())
    # Only the features change: the rest of the network keeps its initialisation.
    rest = [k for k in fresh if not k.startswith("feature_extraction.")]
    assert rest and all(torch.equal(target.state_dict()[k], fresh[k]) for k in rest)


def test_psmnet_features_initialise_fast_partially(tmp_path: Path) -> None:
    source = DeepPruner(DeepPrunerConfig.preset("best-kitti"))
    path = tmp_path / "psmnet.tar"
    _psmnet_style_checkpoint(source, path)
    fast = DeepPruner(DeepPrunerConfig.preset("fast-kitti"))
    own = [k for k in fast.feature_extraction.state_dict() if not k.endswith("num_batches_tracked")]
    count = load_psmnet_features(fast, path)
    assert 0 < count < len(own)
    first = own[0]
    assert torch.equal(fast.feature_extraction.state_dict()[first], source.feature_extraction.state_dict()[first])


def test_psmnet_features_refuse_a_foreign_file(tmp_path: Path) -> None:
    model = DeepPruner(DeepPrunerConfig.preset("best-kitti"))
    other = tmp_path / "other.tar"
    torch.save({"state_dict": {"module.conv.weight": torch.zeros(3)}}, other)
    with pytest.raises(DeepPrunerInputError, match="other.tar: no PSMNet feature_extraction"):
        load_psmnet_features(model, other)
    fast_feats = tmp_path / "fast.tar"
    _psmnet_style_checkpoint(DeepPruner(DeepPrunerConfig.preset("fast-kitti")), fast_feats)
    with pytest.raises(DeepPrunerInputError, match="fast.tar: not PSMNet features for DeepPruner-best"):
        load_psmnet_features(model, fast_feats)


def _config(out: Path, **changes) -> TrainConfig:
    fields = dict(preset="fast-kitti", schedule="kitti", dataset="synthetic", out=str(out), lr=1e-3,
                  crop=(256, 256), batch_size=2, num_workers=0, checkpoint_every=1, log_every=1,
                  synthetic_count=4, synthetic_size=(256, 256), synthetic_seed=3, seed=5, max_steps=1)
    fields.update(changes)
    return TrainConfig(**fields)


def test_frozen_features_do_not_move_and_keep_batch_norm_statistics(tmp_path: Path) -> None:
    config = _config(tmp_path / "run", freeze_features=True)
    trainer = Trainer(config, progress=False)
    trainer._build_data()
    trainer._build_model()
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.log = None  # not needed for one step
    trainer._set_train_mode()
    batch = next(iter(trainer._loader()))
    trainer._train_step([batch])
    after = trainer.model.state_dict()
    feature_keys = [k for k in after if k.startswith("feature_extraction.")]
    assert all(torch.equal(before[k], after[k]) for k in feature_keys)  # weights and running stats
    others = [k for k in after if not k.startswith("feature_extraction.") and after[k].is_floating_point()]
    assert any(not torch.equal(before[k], after[k]) for k in others)
    assert all(not p.requires_grad for p in trainer.model.feature_extraction.parameters())


def test_frozen_feature_batch_norm_keeps_statistics_but_trains_weights(tmp_path: Path) -> None:
    config = _config(tmp_path / "run", freeze_feature_bn=True)
    trainer = Trainer(config, progress=False)
    trainer._build_data()
    trainer._build_model()
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer._set_train_mode()
    trainer._train_step([next(iter(trainer._loader()))])
    after = trainer.model.state_dict()
    stats = [k for k in after if k.startswith("feature_extraction.") and "running_" in k]
    weights = [k for k in after if k.startswith("feature_extraction.") and k.endswith(".weight")]
    assert stats and all(torch.equal(before[k], after[k]) for k in stats)
    assert any(not torch.equal(before[k], after[k]) for k in weights)


def test_bf16_keeps_disparities_float32_and_tracks_float32_losses(tmp_path: Path) -> None:
    if not BF16:  # this CPU cannot: training must say so (checked in test_bf16_run_trains_and_resumes)
        with pytest.raises(DeepPrunerInputError, match="no bfloat16 support"):
            train(_config(tmp_path / "run", bf16=True), progress=False)
        return
    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).train()
    left, right = torch.randn(2, 3, 256, 256), torch.randn(2, 3, 256, 256)
    target = torch.rand(2, 256, 256) * 60 + 1
    noise = [n.expand(2, -1, -1, -1).contiguous() for n in make_patch_match_noise(model.config, 256, 256, seed=3)]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(left, right, patch_match_noise=noise)
    for name in ("disparity", "ca_disparity", "min_disparity", "max_disparity"):
        assert getattr(out, name).dtype == torch.float32, name
    bf16_loss, _ = compute_loss("paper", out, target, 192.0)
    out32 = model(left, right, patch_match_noise=noise)
    fp32_loss, _ = compute_loss("paper", out32, target, 192.0)
    assert torch.isfinite(bf16_loss)
    # Measured on this pair: |bf16 - fp32| / fp32 = 0.5 %; integer samples can move, so 10 % is the bound.
    assert abs(float(bf16_loss) - float(fp32_loss)) / float(fp32_loss) < 0.10


def test_bf16_run_trains_and_resumes(tmp_path: Path) -> None:
    if not BF16:
        with pytest.raises(DeepPrunerInputError, match="no bfloat16 support"):
            train(_config(tmp_path / "run", bf16=True), progress=False)
        return
    summary = train(_config(tmp_path / "run", bf16=True, max_steps=2, freeze_feature_bn=True), progress=False)
    assert summary["steps"] == 2 and summary["final_loss"] is not None
    assert summary["final_loss"] == summary["final_loss"]  # not NaN
