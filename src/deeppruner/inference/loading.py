"""From the command line's model options to a ready predictor."""

from __future__ import annotations

from pathlib import Path

from ..errors import DeepPrunerInputError
from ..io import PathLike
from ..network.config import DEFAULT_MODEL, DEFAULT_PRESET
from .combine import CombinedPredictor, embedded_filter_weight, split_model_spec
from .precision import apply_precision, check_precision
from .predictor import DEFAULT_FILTER, Predictor, TorchPredictor, check_filter, with_filter


def default_model_spec(model: str | None, preset: str | None = None, random_weights: bool = False,
                       backend: str | None = None, onnx_path: PathLike | None = None) -> str | None:
    """``model``, or :data:`~deeppruner.network.config.DEFAULT_MODEL` where the options name no
    model at all (both embedded networks, each pixel from the less uncertain; ``--model
    best-kitti`` is Best alone).

    ``--preset`` alone, ``--random-weights`` (untrained weights of the default preset) and an
    ONNX file keep their single-model meaning.
    """
    if model is None and preset is None and not random_weights and backend != "onnxruntime" and onnx_path is None:
        return DEFAULT_MODEL
    return model


def model_label(model: str | None, preset: str | None = None, random_weights: bool = False) -> str:
    """How reports name the model the options select: the ``--model`` spec as given (a preset,
    a checkpoint path or a ``+``-joined list), else ``--preset``, else the default.  Reads no
    file (the predictor has already loaded it)."""
    return default_model_spec(model, preset, random_weights) or preset or DEFAULT_PRESET


def resolve_model(spec: str | None, preset: str | None = None,
                  random_weights: bool = False) -> tuple[str | None, Path | str | None]:
    """(preset or None, weights) for :func:`deeppruner.load_model` from the model options.

    ``--model PRESET`` (or ``--preset PRESET`` alone; default ``DEFAULT_PRESET``) means that
    preset's shipped weights (``load_model`` refuses a preset without them) or, with
    ``--random-weights``, seeded untrained ones.  ``--model PRESET --preset OTHER`` is a
    conflict and refused.  For a checkpoint file the network comes from the file's stored
    config (our format; ``--preset`` must then agree with it) or, for an official checkpoint,
    from ``--preset``, else from its structure (best/fast) and its file name, which must say
    ``kitti`` or ``sceneflow`` (that decides the post-CRP sampler; a renamed file would
    silently get the wrong one).
    """
    from ..network.config import PRESETS
    from ..network.model import DEFAULT_PRESET, RANDOM_WEIGHTS

    PRESETS = PRESETS + ("psmnet",)  # noqa: N806 - PSMNet (network.psmnet) takes the same options
    if preset is not None and preset not in PRESETS:
        raise DeepPrunerInputError(f"--preset: unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if spec is None or spec in PRESETS:
        if spec is not None and preset is not None and preset != spec:
            raise DeepPrunerInputError(
                f"--model {spec} and --preset {preset} name two different presets; give one "
                "(--preset only describes a checkpoint file given with --model)")
        return (spec or preset or DEFAULT_PRESET), (RANDOM_WEIGHTS if random_weights else None)
    path = Path(spec)
    if not path.exists():
        raise DeepPrunerInputError(
            f"{spec}: no such checkpoint file (and not a preset: {', '.join(PRESETS)})")
    if random_weights:
        raise DeepPrunerInputError(f"--random-weights: cannot be combined with the checkpoint file {spec}")
    from ..network.weights import checkpoint_config, extract_state_dict, guess_variant, read_checkpoint

    data = read_checkpoint(path)
    if preset is not None or checkpoint_config(data, path) is not None:
        return preset, path
    variant = guess_variant(extract_state_dict(data, path)) or "fast"
    if variant == "psmnet":
        return "psmnet", path
    name = path.name.lower()
    datasets = [d for d in ("kitti", "sceneflow") if d in name]
    if len(datasets) != 1:
        raise DeepPrunerInputError(
            f"{path}: official checkpoint whose file name does not say kitti or sceneflow, which "
            f"decides its post-CRP sampler; pass --preset {variant}-kitti or --preset {variant}-sceneflow")
    return f"{variant}-{datasets[0]}", path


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


def resolve_filter(name: str, model: str | None = None, preset: str | None = None, random_weights: bool = False,
                   backend: str | None = None, onnx_path: PathLike | None = None) -> str:
    """The concrete ``--filter`` for these model options: ``auto`` is ``fusion`` for the embedded
    ``best-kitti+fast-kitti`` (the default model) and ``median`` for anything else; ``fusion``
    for another model is refused (one line).  Other names are checked and returned as given."""
    from .fusing import check_fusion_parts, fusion_applies

    check_filter(name)
    if name not in ("auto", "fusion"):
        return name
    spec = default_model_spec(model, preset, random_weights, backend, onnx_path)
    parts = split_model_spec(spec) if preset is None and onnx_path is None else [spec or preset]
    if name == "fusion":
        check_fusion_parts(parts, random_weights, backend)
        return name
    return "fusion" if fusion_applies(parts, random_weights, backend) else "median"


def load_predictor(model: str | None = None, preset: str | None = None, device: str = "cpu",
                   backend: str | None = None, onnx_path: PathLike | None = None,
                   precision: str = "auto", random_weights: bool = False,
                   filter: str = DEFAULT_FILTER,  # noqa: A002 - the --filter option
                   align: str = "auto", scale: float | str = "auto", planes: str = "auto") -> Predictor:
    """A ready predictor for ``--model/--preset/--device/--backend/--onnx/--precision/--random-weights/--filter/--planes``.

    ``--model`` may be a preset, a checkpoint or an ``.onnx`` file (see :func:`resolve_backend`),
    or several of them joined by ``+`` (``best-kitti+fast-kitti``): a
    :class:`~deeppruner.inference.combine.CombinedPredictor` that keeps each pixel from the least
    uncertain model.  With no model, preset or ONNX file it is ``DEFAULT_MODEL`` (:func:`default_model_spec`).
    ``precision`` (torch backend only) is one of :data:`PRECISIONS`; see :func:`apply_precision`.
    ``filter`` is one of :data:`~deeppruner.inference.predictor.FILTERS` (see :func:`resolve_filter`
    for ``"auto"``, the default): ``"median"`` wraps the predictor in :class:`FilteredPredictor`,
    ``"joint"`` too, filtering a combined model's maps together, and ``"fusion"`` (the embedded
    ``best-kitti+fast-kitti`` only) adds the learned fusion; ``"none"`` gives the network's own map.
    ``planes`` (``--planes``): ``"auto"`` follows any filter but ``"none"`` with the plane stage of
    :mod:`~deeppruner.inference.planes` (weakly textured segments the map supports as planes
    become those planes); ``"off"`` skips it.
    ``align`` (``--vertical-align``, one of :data:`~deeppruner.inference.alignment.ALIGN_MODES`):
    ``"auto"`` wraps the result in an :class:`~deeppruner.inference.alignment.AlignedPredictor`,
    which measures each pair's vertical misalignment after predicting and predicts again from a
    row-corrected right image when it reaches 0.5 px; ``"off"`` leaves the pair as given.
    ``scale`` (``--scale``, in (0, 1]) below 1 runs everything but the alignment check on both
    images resized by it (:class:`~deeppruner.inference.scaling.ScaledPredictor`); ``"auto"``
    chooses it per pair from a classical probe of the pair's disparity range
    (:class:`~deeppruner.inference.scaling.AutoScaledPredictor`).
    """
    from ..network.devices import check_device
    from .alignment import check_align, with_alignment
    from .planes import check_planes
    from .scaling import check_scale, with_scale

    check_device(device)
    check_align(align)
    check_scale(scale)
    check_planes(planes)
    filter = resolve_filter(filter, model, preset, random_weights, backend, onnx_path)  # before the (slow) load
    model = default_model_spec(model, preset, random_weights, backend, onnx_path)
    parts = split_model_spec(model)
    if len(parts) == 1:
        single = _load_unfiltered(model, preset, device, backend, onnx_path, precision, random_weights)
        return with_alignment(with_scale(with_filter(single, filter, device, planes), scale), align)
    if preset is not None or onnx_path is not None:
        raise DeepPrunerInputError(
            f"--model {model}: a '+'-joined list of models takes no --preset or --onnx "
            "(name presets, checkpoint files with their config, or .onnx files in the list)")
    combined = CombinedPredictor([_load_unfiltered(part, None, device, backend, None, precision, random_weights)
                                  for part in parts])
    return with_alignment(with_scale(with_filter(combined, filter, device, planes), scale), align)


def _load_unfiltered(model: str | None, preset: str | None, device: str, backend: str | None,
                     onnx_path: PathLike | None, precision: str, random_weights: bool) -> Predictor:
    backend, onnx_path = resolve_backend(model, backend, onnx_path)
    if backend == "onnxruntime":
        if onnx_path is None:
            raise DeepPrunerInputError(
                "--backend onnxruntime: needs an ONNX file, --model FILE.onnx or --onnx FILE "
                "(see deeppruner export)")
        if random_weights:
            raise DeepPrunerInputError("--random-weights: only used with --backend torch "
                                       "(the ONNX file holds its weights)")
        from .export import OnnxPredictor

        return OnnxPredictor(onnx_path, device=device)
    if backend != "torch":
        raise DeepPrunerInputError(f"--backend: unknown backend {backend!r}; choose torch or onnxruntime")
    check_precision(precision)
    from ..network.model import load_model

    name, weights = resolve_model(model, preset, random_weights)
    try:
        net = load_model(name, weights, device=device)
    except DeepPrunerInputError:
        raise
    except ValueError as exc:
        raise DeepPrunerInputError(str(exc).splitlines()[0]) from None
    return TorchPredictor(apply_precision(net, precision), filter_weight=embedded_filter_weight(name, weights))
