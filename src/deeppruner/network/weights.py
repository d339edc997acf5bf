"""Loading and saving weights: official DeepPruner checkpoints and our own format.

Every file is read with ``torch.load(weights_only=True)``, so a checkpoint can never run code.
Official checkpoints are ``{'state_dict': ...}`` saved from ``nn.DataParallel`` (``module.``
prefixes, extra keys such as ``epoch`` ignored); their parameter names are mapped onto ours by
:func:`from_official_names`.  Our format is
``{'format': 'deeppruner', 'version': 1, 'config': {...}, 'state_dict': {...}, 'meta': {...}}``.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from .config import DeepPrunerConfig
from ..errors import DeepPrunerInputError

FORMAT_NAME = "deeppruner"
FORMAT_VERSION = 1

# Official prefix -> our prefix, most specific first.
_OFFICIAL_PREFIXES: tuple[tuple[str, str], ...] = (
    ("cost_aggregator.dres0.", "aggregation.stem.0."),
    ("cost_aggregator.dres1.", "aggregation.stem.1."),
    ("cost_aggregator.", "aggregation.hourglass."),
    ("dres0.", "range_predictor.stem.0."),
    ("dres1.", "range_predictor.stem.1."),
    ("min_disparity_predictor.", "range_predictor.lower.hourglass."),
    ("max_disparity_predictor.", "range_predictor.upper.hourglass."),
    ("min_disparity_conv.", "range_predictor.lower.bound_conv."),
    ("max_disparity_conv.", "range_predictor.upper.bound_conv."),
    ("min_disparity_features_conv.", "range_predictor.lower.feature_conv."),
    ("max_disparity_features_conv.", "range_predictor.upper.feature_conv."),
    ("ca_disparity_conv.", "refinement.disparity_conv."),
    ("ca_features_conv.", "refinement.feature_conv."),
    ("refinement_net.conv1.", "refinement.stages.0.body."),
    ("refinement_net.classif1.", "refinement.stages.0.head."),
    ("refinement_net1.conv1.", "refinement.stages.1.body."),
    ("refinement_net1.classif1.", "refinement.stages.1.head."),
)


def from_official_names(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename an official state dict's keys to this package's module layout.

    ``module.`` prefixes from ``nn.DataParallel`` are stripped; keys already in our layout
    pass through unchanged.
    """
    renamed: dict[str, torch.Tensor] = {}
    for key, value in state_dict.items():
        if key.startswith("module."):
            key = key[len("module."):]
        for old, new in _OFFICIAL_PREFIXES:
            if key.startswith(old):
                key = new + key[len(old):]
                break
        renamed[key] = value
    return renamed


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint file safely; errors are one-line :class:`DeepPrunerInputError`s."""
    path = Path(path)
    if not path.is_file():
        raise DeepPrunerInputError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "weights only" in str(exc).lower() or "weights_only" in str(exc).lower():
            reason = "it contains pickled objects other than tensors (refused: a checkpoint must not run code)"
        raise DeepPrunerInputError(f"{path}: not a loadable checkpoint: {reason}") from None
    except Exception as exc:  # zip/EOF/format errors from a truncated or foreign file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DeepPrunerInputError(f"{path}: corrupt or not a PyTorch checkpoint ({first})") from None
    if not isinstance(data, dict):
        raise DeepPrunerInputError(f"{path}: checkpoint holds a {type(data).__name__}, not a dict of weights")
    return data


def extract_state_dict(data: Mapping[str, Any], path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The model weights of a checkpoint dict (official, ours, or a bare state dict), our names."""
    state = data.get("state_dict", data) if isinstance(data.get("state_dict", None), Mapping) else data
    tensors = {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}
    if not tensors:
        raise DeepPrunerInputError(f"{path}: checkpoint contains no weight tensors")
    return from_official_names(tensors)


def guess_variant(state_dict: Mapping[str, torch.Tensor]) -> str | None:
    """'best', 'fast' or 'psmnet' from the weights' structure, or None if it cannot be told."""
    if any(k.startswith(("classif3.", "hourglasses.2.")) for k in state_dict):
        return "psmnet"
    if any(k.startswith("refinement.stages.1.") for k in state_dict):
        return "fast"
    if any(k.startswith("feature_extraction.branch1.") for k in state_dict):
        return "best"
    return None


def checkpoint_config(data: Mapping[str, Any], path: str | os.PathLike[str]) -> DeepPrunerConfig | None:
    """The full network configuration a checkpoint of ours stores (``"config"``), else None.

    Official checkpoints store none (None).  A ``"config"`` entry that is not a valid
    configuration is a one-line :class:`DeepPrunerInputError`: guessing would silently give
    another network than the one trained.
    """
    raw = data.get("config")
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise DeepPrunerInputError(f"{path}: checkpoint 'config' entry is a {type(raw).__name__}, not a dict")
    try:
        return DeepPrunerConfig.from_dict(dict(raw))
    except (TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DeepPrunerInputError(f"{path}: checkpoint 'config' is not a DeepPruner configuration ({first})") from None


def check_state_fits(state: Mapping[str, torch.Tensor], own: Mapping[str, torch.Tensor],
                     path: str | os.PathLike[str], network: str, optional: frozenset[str] = frozenset()) -> None:
    """Refuse ``state`` unless it has exactly ``own``'s keys (``optional`` ones may be absent)
    with equal shapes.

    The one-line :class:`DeepPrunerInputError` names ``path`` and ``network`` and lists the
    first few missing, unexpected and wrong-shape keys of each kind, with their counts.
    """
    missing = [k for k in own if k not in state and k not in optional]
    unexpected = [k for k in state if k not in own]
    wrong_shape = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or wrong_shape:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong_shape)):
            if keys:
                parts.append(f"{label}: {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''} ({len(keys)} keys)")
        raise DeepPrunerInputError(f"{path}: weights do not fit {network}: " + "; ".join(parts))


def load_weights(model: torch.nn.Module, path: str | os.PathLike[str],
                 data: Mapping[str, Any] | None = None) -> None:
    """Load a checkpoint file into ``model`` (strictly: every key and shape must match).

    ``data`` is the file's contents when the caller has read it already.  Raises
    :class:`DeepPrunerInputError` (a ``ValueError``) naming the file and the first
    mismatching keys for a wrong-variant, foreign or corrupt checkpoint.
    """
    if data is None:
        data = read_checkpoint(path)
    state = extract_state_dict(data, path)
    config: DeepPrunerConfig = model.config  # type: ignore[assignment]
    variant = guess_variant(state)
    if variant is not None and variant != config.variant:
        raise DeepPrunerInputError(
            f"{path}: this is a DeepPruner-{variant} checkpoint, but the model is DeepPruner-{config.variant}")
    own = model.state_dict()
    check_state_fits(state, own, path, f"DeepPruner-{config.variant}")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=True)
    model.weights_source = str(path)


def save_weights(model: torch.nn.Module, path: str | os.PathLike[str], half: bool = False,
                 meta: Mapping[str, Any] | None = None) -> None:
    """Save ``model`` in our format, atomically (temporary file, then rename).

    ``half`` stores floating-point tensors as float16 (they are cast back on loading).
    """
    state = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone()
             for k, v in model.state_dict().items()}
    payload = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
               "config": model.config.to_dict(), "state_dict": state, "meta": dict(meta or {})}
    atomic_torch_save(payload, path)


def average_weights(paths: Sequence[str | os.PathLike[str]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of several checkpoints' weights (snapshots of one run).

    Averaging the snapshots of a noisy stretch of training (small batches, a constant rate)
    lands nearer the middle of the valley than any one of them.  Floating tensors are averaged
    in float64 and returned as float32; integer ones (batch-norm counters) come from the last
    file.  Every file must hold the same keys and shapes as the first; otherwise a one-line
    :class:`DeepPrunerInputError` names the file.
    """
    if len(paths) < 2:
        raise DeepPrunerInputError(f"averaging needs at least two checkpoint files, got {len(paths)}")
    first = extract_state_dict(read_checkpoint(paths[0]), paths[0])
    sums = {k: v.double() if v.is_floating_point() else v for k, v in first.items()}
    for path in paths[1:]:
        state = extract_state_dict(read_checkpoint(path), path)
        check_state_fits(state, first, path, f"the weights of {paths[0]}")
        for k, v in state.items():
            sums[k] = sums[k] + v.double() if v.is_floating_point() else v
    return {k: (v / len(paths)).float() if v.is_floating_point() else v for k, v in sums.items()}


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save`` through :func:`deeppruner.io.atomic_write`, readable by the owner only (0600).

    An ``OSError`` (disk full, read-only folder, a file where the folder should be) is a
    one-line :class:`DeepPrunerInputError` naming ``path``; no partial file is left.
    """
    from ..io import _reason, atomic_write

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DeepPrunerInputError(f"{path}: cannot write ({_reason(exc)})") from None
    with atomic_write(path, mode=0o600) as tmp:
        torch.save(obj, tmp)


def load_psmnet_features(model: torch.nn.Module, path: str | os.PathLike[str]) -> int:
    """Copy a PSMNet checkpoint's feature-extractor tensors into ``model.feature_extraction``.

    The two nets name their layers differently (PSMNet counts its ReLU modules inside each
    ``Sequential``) but declare them in the same order, so tensors are paired by position
    (``num_batches_tracked`` counters, which old PSMNet files lack, skipped on our side).
    DeepPruner-Best's feature extractor is PSMNet's layer for layer: every pair must agree in
    shape and kind (else :class:`DeepPrunerInputError`).  DeepPruner-Fast shares most layers but
    not all; for it each pair that agrees is copied (an initialisation) and the rest keep their
    values.  Returns the number of tensors copied.
    """
    data = read_checkpoint(path)
    state = data.get("state_dict", data)
    prefix = "feature_extraction."
    theirs = [(k, v) for k, v in state.items() if isinstance(v, torch.Tensor)
              and k.removeprefix("module.").startswith(prefix) and not k.endswith("num_batches_tracked")]
    if not theirs:
        raise DeepPrunerInputError(f"{path}: no PSMNet feature_extraction.* tensors in this checkpoint")
    current = model.feature_extraction.state_dict()
    own = [(k, v) for k, v in current.items() if not k.endswith("num_batches_tracked")]
    pairs = [(ours, value) for (ours, mine), (name, value) in zip(own, theirs)
             if tuple(mine.shape) == tuple(value.shape) and ours.rsplit(".", 1)[-1] == name.rsplit(".", 1)[-1]]
    variant = model.config.variant  # type: ignore[union-attr]
    if variant == "best" and (len(pairs) != len(own) or len(theirs) != len(own)):
        raise DeepPrunerInputError(f"{path}: not PSMNet features for DeepPruner-best: {len(pairs)} of {len(own)} "
                                   f"tensors agree in order and shape ({len(theirs)} in the file)")
    if not pairs:
        raise DeepPrunerInputError(f"{path}: no PSMNet feature tensor fits DeepPruner-{variant}")
    with torch.no_grad():
        for key, value in pairs:
            current[key].copy_(value.to(current[key].dtype))
    return len(pairs)
