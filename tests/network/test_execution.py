"""ExecutionOptions, ``with_execution`` and stage hooks: how a network can be run."""

from __future__ import annotations

import contextlib
import dataclasses

import pytest
import torch

from deeppruner import DeepPruner, DeepPrunerConfig, ExecutionOptions
from deeppruner.inference.optimize import optimize_for_inference


def test_options_are_one_frozen_attribute_replaced_by_a_method():
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti"))
    assert model.execution == ExecutionOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.execution.reference_kernels = True  # type: ignore[misc]
    assert model.with_execution(reference_kernels=True) is model
    assert model.execution == ExecutionOptions(reference_kernels=True)
    model.with_execution(ExecutionOptions(patch_match_threads=1))
    assert model.execution.patch_match_threads == 1 and not model.execution.reference_kernels
    with pytest.raises(TypeError):
        model.with_execution(no_such_switch=True)
    with pytest.raises(TypeError):
        model.with_execution({"reference_kernels": True})  # type: ignore[arg-type]


def test_optimize_for_inference_returns_a_model_with_optimised_options():
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    fast = optimize_for_inference(model)
    assert fast.execution == ExecutionOptions(reference_kernels=False, patch_match_threads=1,
                                              factored_volumes=True, matmul_correlation=True)
    assert model.execution == ExecutionOptions()


def test_stage_hooks_wrap_each_stage_and_are_removable():
    torch.manual_seed(0)
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti")).eval()
    seen: list[str] = []
    other: list[str] = []

    def hook(name):
        seen.append(name)
        return contextlib.nullcontext()

    left, right = torch.randn(1, 3, 256, 256), torch.randn(1, 3, 256, 256)
    handle = model.register_stage_hook(hook)
    with model.register_stage_hook(lambda n: other.append(n) or contextlib.nullcontext()):
        with torch.inference_mode():
            model(left, right)
    assert seen == other == ["feature_extraction", "patch_match_1", "confidence_range", "patch_match_2",
                             "cost_aggregation", "refinement"]
    handle.remove()
    with torch.inference_mode():
        model(left, right)
    assert len(seen) == 6 and len(other) == 6
