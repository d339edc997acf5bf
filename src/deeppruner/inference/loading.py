"""From the command line's model options to a ready predictor."""

from __future__ import annotations

from pathlib import Path

from ..errors import DeepPrunerInputError
from ..io import PathLike
from .precision import apply_precision, check_precision
from .predictor import Predictor, TorchPredictor

def resolve_model(spec: str | None, preset: str | None = None) -> tuple[str, Path | None]:
    """(preset, weights path or None) from ``--model PRESET_OR_PATH`` and ``--preset``.

    A preset name means that preset's default weights.  For a checkpoint path without
    ``--preset`` the preset is read from the checkpoint's stored config (our format) or
    guessed from its weights (official checkpoints: ``best``/``fast`` from the structure,
    ``sceneflow`` if the file name says so, else ``kitti``).
    """
    from ..network.config import PRESETS
    from ..network.model import DEFAULT_PRESET

    if preset is not None and preset not in PRESETS:
        raise DeepPrunerInputError(f"--preset: unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if spec is None or spec in PRESETS:
        return (spec or preset or DEFAULT_PRESET), None
    path = Path(spec)
    if not path.exists():
        raise DeepPrunerInputError(
            f"{spec}: no such checkpoint file (and not a preset: {', '.join(PRESETS)})")
    if preset is not None:
        return preset, path
    from ..network.config import DeepPrunerConfig
    from ..network.weights import extract_state_dict, guess_variant, read_checkpoint

    data = read_checkpoint(path)
    if isinstance(data.get("config"), dict):
        try:
            cfg = DeepPrunerConfig.from_dict(data["config"])
            dataset = "kitti" if cfg.post_crp_sampler == "uniform" else "sceneflow"
            return f"{cfg.variant}-{dataset}", path
        except (TypeError, ValueError):
            pass  # a config we cannot read: fall back to guessing from the weights
    variant = guess_variant(extract_state_dict(data, path)) or "fast"
    dataset = "sceneflow" if "sceneflow" in path.name.lower() else "kitti"
    return f"{variant}-{dataset}", path


def resolve_backend(model: str | None, backend: str | None,
                    onnx_path: PathLike | None) -> tuple[str, PathLike | None]:
    """(backend, ONNX file) from ``--model``, ``--backend`` and ``--onnx``.

    A ``--model`` path ending in ``.onnx`` is the ONNX file (backend ``onnxruntime``); without
    ``--backend`` the backend is ``onnxruntime`` when an ONNX file is given, else ``torch``.
    """
    if model is not None and str(model).lower().endswith(".onnx"):
        if onnx_path is not None and Path(onnx_path) != Path(model):
            raise DeepPrunerInputError(
                f"{model}: --model and --onnx name two different ONNX files; give one of them")
        if backend == "torch":
            raise DeepPrunerInputError(
                f"{model}: an ONNX file runs with --backend onnxruntime, not --backend torch")
        return "onnxruntime", model
    if backend is None:
        backend = "onnxruntime" if onnx_path is not None else "torch"
    return backend, onnx_path


def load_predictor(model: str | None = None, preset: str | None = None, device: str = "cpu",
                   backend: str | None = None, onnx_path: PathLike | None = None,
                   precision: str = "fp32") -> Predictor:
    """A ready predictor for the options ``--model/--preset/--device/--backend/--onnx/--precision``.

    ``--model`` may be a preset, a checkpoint or an ``.onnx`` file (see :func:`resolve_backend`).
    ``precision`` (torch backend only) is one of :data:`PRECISIONS`; see :func:`apply_precision`.
    """
    backend, onnx_path = resolve_backend(model, backend, onnx_path)
    if backend == "onnxruntime":
        if onnx_path is None:
            raise DeepPrunerInputError(
                "--backend onnxruntime: needs an ONNX file, --model FILE.onnx or --onnx FILE "
                "(see deeppruner export)")
        from .export import OnnxPredictor

        return OnnxPredictor(onnx_path, device=device)
    if backend != "torch":
        raise DeepPrunerInputError(f"--backend: unknown backend {backend!r}; choose torch or onnxruntime")
    check_precision(precision)
    import torch

    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise DeepPrunerInputError(f"--device {device}: CUDA is not available on this machine")
    from ..network.model import load_model

    name, weights = resolve_model(model, preset)
    try:
        net = load_model(name, weights, device=device)
    except DeepPrunerInputError:
        raise
    except ValueError as exc:
        raise DeepPrunerInputError(str(exc).splitlines()[0]) from None
    return TorchPredictor(apply_precision(net, precision))
