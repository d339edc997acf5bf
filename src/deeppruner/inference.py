"""Running a model on real stereo pairs: finding pairs, checking them, predicting, saving.

This is the library behind ``deeppruner predict`` and ``deeppruner demo``; the command modules
only parse arguments and call these functions.

Decisions documented here
-------------------------
* **Pairs** (:func:`find_pairs`): LEFT and RIGHT are two image files, two folders (pairs are
  matched by file name; a file without a partner is an error naming it) or two glob patterns
  (matched by file name the same way).
* **Sizes**: any height and width from :data:`MIN_IMAGE_SIDE` (16) px up are accepted; the
  model pads to its size multiple (at least 256) and crops back, so 100x100 works.  Smaller
  images (a 1-pixel-high strip, say) are rejected: padding them to 256 would leave almost no
  image for the network to match.  Left and right must have the same size.
* **Memory** (:func:`estimate_memory_bytes`): a rough model of CPU inference memory,
  ``400 MB + bytes_per_pixel * padded_pixels`` with 1.5 kB/px for Fast and 5 kB/px for Best
  (measured peak RSS on CPU, float32, plus a margin).  If this exceeds the memory the system
  reports as available (``MemAvailable`` in /proc/meminfo, lowered by a cgroup limit if
  one is set), the image is refused with a message giving both numbers; nothing is tiled.
  On CUDA the estimate is compared with the device's free memory instead.
* **Determinism**: PatchMatch draws random particles; :func:`make_patch_match_noise` draws
  them from a seeded generator (seed 0 by default), so the same pair always gives the same
  disparity, and the PyTorch and ONNX backends see identical noise.
* **Output names** (:func:`output_stem`): ``<OUT_DIR>/<left stem>_disp.png`` etc.; see
  :func:`save_prediction` for the full list.
"""

from __future__ import annotations

import glob
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from .errors import DeepPrunerInputError
from .io import PathLike, read_image
from . import outputs

__all__ = [
    "IMAGE_SUFFIXES",
    "MIN_IMAGE_SIDE",
    "PairResult",
    "Predictor",
    "TorchPredictor",
    "available_memory_bytes",
    "check_memory",
    "check_pair_sizes",
    "estimate_memory_bytes",
    "find_pairs",
    "load_predictor",
    "make_patch_match_noise",
    "output_stem",
    "peek_image_size",
    "predict_pairs",
    "resolve_model",
    "save_prediction",
]

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif",
                                   ".tiff", ".webp")
MIN_IMAGE_SIDE = 16
_BYTES_PER_PIXEL = {"fast": 1500, "best": 5000}
_FIXED_BYTES = 400 * 2 ** 20


# --------------------------------------------------------------------------- pairs

def _is_glob(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _match_by_name(lefts: list[Path], rights: list[Path], left_src: str,
                   right_src: str) -> list[tuple[Path, Path]]:
    right_by_name = {p.name: p for p in rights}
    left_names = {p.name for p in lefts}
    for p in lefts:
        if p.name not in right_by_name:
            raise DeepPrunerInputError(f"{p}: no right image named {p.name!r} in {right_src}")
    for p in rights:
        if p.name not in left_names:
            raise DeepPrunerInputError(f"{p}: no left image named {p.name!r} in {left_src}")
    return [(p, right_by_name[p.name]) for p in lefts]


def find_pairs(left: PathLike, right: PathLike) -> list[tuple[Path, Path]]:
    """Stereo pairs from two image files, two folders or two glob patterns.

    Folders and globs are matched by file name (``left/000001.png`` with
    ``right/000001.png``); a file without a partner raises :class:`DeepPrunerInputError`
    naming it, as do missing paths and empty folders or patterns.
    """
    left_s, right_s = str(left), str(right)
    if _is_glob(left_s) or _is_glob(right_s):
        if not (_is_glob(left_s) and _is_glob(right_s)):
            raise DeepPrunerInputError(
                f"{left_s if not _is_glob(left_s) else right_s}: LEFT and RIGHT must both be glob "
                "patterns, both folders or both files")
        lefts = sorted(Path(p) for p in glob.glob(left_s) if Path(p).is_file())
        rights = sorted(Path(p) for p in glob.glob(right_s) if Path(p).is_file())
        for pattern, found in ((left_s, lefts), (right_s, rights)):
            if not found:
                raise DeepPrunerInputError(f"{pattern}: glob pattern matches no files")
        return _match_by_name(lefts, rights, right_s, left_s)
    lp, rp = Path(left_s), Path(right_s)
    for p in (lp, rp):
        if not p.exists():
            raise DeepPrunerInputError(f"{p}: file not found")
    if lp.is_dir() != rp.is_dir():
        raise DeepPrunerInputError(
            f"{lp if lp.is_dir() else rp}: is a folder but {rp if lp.is_dir() else lp} is a file; "
            "give two files or two folders")
    if not lp.is_dir():
        return [(lp, rp)]
    lefts, rights = _images_in(lp), _images_in(rp)
    for folder, found in ((lp, lefts), (rp, rights)):
        if not found:
            raise DeepPrunerInputError(f"{folder}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return _match_by_name(lefts, rights, str(rp), str(lp))


def peek_image_size(path: PathLike) -> tuple[int, int] | None:
    """(height, width) from the image header without decoding pixels; None if unreadable.

    Unreadable files are left for :func:`deeppruner.io.read_image` to report properly.
    """
    from PIL import Image

    try:
        with Image.open(path) as img:
            return img.height, img.width
    except Exception:  # noqa: BLE001 - any failure here is reported by read_image later
        return None


def check_pair_sizes(left: PathLike, right: PathLike, left_size: tuple[int, int] | None,
                     right_size: tuple[int, int] | None) -> None:
    """Raise if the two views differ in size or are smaller than :data:`MIN_IMAGE_SIDE`."""
    if left_size is not None and right_size is not None and left_size != right_size:
        raise DeepPrunerInputError(
            f"{left} is {left_size[1]}x{left_size[0]} but {right} is {right_size[1]}x{right_size[0]} "
            "(width x height); a stereo pair must have one size")
    for path, size in ((left, left_size), (right, right_size)):
        if size is not None and min(size) < MIN_IMAGE_SIDE:
            raise DeepPrunerInputError(
                f"{path}: image is {size[1]}x{size[0]} (width x height); both sides must be at "
                f"least {MIN_IMAGE_SIDE} px for stereo matching")


# --------------------------------------------------------------------------- memory

def padded_size(config: Any, height: int, width: int) -> tuple[int, int]:
    """Network input size for an image: up to ``config.size_multiple``, at least ``min_size``."""
    m, lo = config.size_multiple, getattr(config, "min_size", 256)
    return max(lo, -(-height // m) * m), max(lo, -(-width // m) * m)


def estimate_memory_bytes(config: Any, height: int, width: int) -> int:
    """Rough peak memory of one inference at ``height`` x ``width`` (see the module docstring)."""
    ph, pw = padded_size(config, height, width)
    return _FIXED_BYTES + _BYTES_PER_PIXEL.get(config.variant, 5000) * ph * pw


def available_memory_bytes(device: str = "cpu") -> int | None:
    """Memory available for inference on ``device`` in bytes, or None if it cannot be told.

    CPU: ``MemAvailable`` from /proc/meminfo, lowered to the cgroup v2 headroom
    (``memory.max - memory.current``) when a limit is set.  CUDA: the device's free memory.
    """
    if str(device).startswith("cuda"):
        import torch

        try:
            return int(torch.cuda.mem_get_info(torch.device(device))[0])
        except Exception:  # noqa: BLE001 - no CUDA: let the caller's device check report it
            return None
    available = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            headroom = int(limit) - used
            available = headroom if available is None else min(available, headroom)
    except (OSError, ValueError):
        pass
    return available


def check_memory(path: PathLike, config: Any, height: int, width: int, device: str = "cpu",
                 available: int | None = None) -> None:
    """Refuse an image whose estimated inference memory exceeds what is available."""
    need = estimate_memory_bytes(config, height, width)
    have = available_memory_bytes(device) if available is None else available
    if have is not None and need > have:
        raise DeepPrunerInputError(
            f"{path}: image of {width}x{height} needs about {need / 2 ** 30:.1f} GiB for inference "
            f"but only {have / 2 ** 30:.1f} GiB is available; downscale it or crop it")


# --------------------------------------------------------------------------- models

def make_patch_match_noise(config: Any, height: int, width: int, seed: int = 0,
                           batch: int = 1) -> list["Any"]:
    """Seeded PatchMatch particle offsets for a padded ``height`` x ``width`` network input.

    One (B, K, H/s, W/s) float32 tensor in [0, 1) per PatchMatch call: K =
    ``patch_match.sample_count`` (12) for the first, and for the ``patch_match`` post-CRP
    sampler (the ``*-sceneflow`` presets) a second with K = ``post_crp_sample_count`` (7).
    """
    import torch

    gen = torch.Generator().manual_seed(seed)
    s = config.scale
    counts = [config.patch_match.sample_count]
    if getattr(config, "use_crp", True) and config.post_crp_sampler == "patch_match":
        counts.append(config.post_crp_sample_count)
    return [torch.rand(batch, k, height // s, width // s, generator=gen) for k in counts]


def resolve_model(spec: str | None, preset: str | None = None) -> tuple[str, Path | None]:
    """(preset, weights path or None) from ``--model PRESET_OR_PATH`` and ``--preset``.

    A preset name means that preset's default weights.  For a checkpoint path without
    ``--preset`` the preset is read from the checkpoint's stored config (our format) or
    guessed from its weights (official checkpoints: ``best``/``fast`` from the structure,
    ``sceneflow`` if the file name says so, else ``kitti``).
    """
    from .config import PRESETS

    if preset is not None and preset not in PRESETS:
        raise DeepPrunerInputError(f"--preset: unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if spec is None or spec in PRESETS:
        return (spec or preset or "fast-kitti"), None
    path = Path(spec)
    if not path.exists():
        raise DeepPrunerInputError(
            f"{spec}: no such checkpoint file (and not a preset: {', '.join(PRESETS)})")
    if preset is not None:
        return preset, path
    from .config import DeepPrunerConfig
    from .weights import extract_state_dict, guess_variant, read_checkpoint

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


class Predictor:
    """What :func:`predict_pairs` needs: ``config`` and ``predict(left, right, noise_seed)``."""

    config: Any
    weights_source: str = "unknown"
    name: str = "predictor"

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(disparity, uncertainty) float32 HxW for HxWx3 uint8 images."""
        raise NotImplementedError

    def max_image_size(self) -> tuple[int, int] | None:
        """Largest (height, width) accepted, or None for any size."""
        return None


class TorchPredictor(Predictor):
    """A :class:`deeppruner.DeepPruner` with seeded PatchMatch noise."""

    name = "torch"

    def __init__(self, model: Any) -> None:
        self.model = model
        self.config = model.config
        self.weights_source = getattr(model, "weights_source", "unknown")

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty via ``model.predict`` with :func:`make_patch_match_noise`."""
        ph, pw = self.model.padded_size(*left_rgb.shape[:2])
        device = next(self.model.parameters()).device
        noise = [n.to(device) for n in make_patch_match_noise(self.config, ph, pw, seed)]
        # torch.from_numpy warns on read-only arrays (Pillow gives those); copying is cheap.
        left_rgb, right_rgb = (np.array(a, copy=not a.flags.writeable) for a in (left_rgb, right_rgb))
        return self.model.predict(left_rgb, right_rgb, patch_match_noise=noise)


PRECISIONS = ("exact", "fp32", "bf16")


def _check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise DeepPrunerInputError(f"--precision: unknown value {precision!r}; choose one of {', '.join(PRECISIONS)}")


def apply_precision(model: Any, precision: str) -> Any:
    """The model to run for a ``--precision`` setting.

    ``"exact"`` is the model itself: the official code's float operations, equal to the
    reference fixtures.  ``"fp32"`` is :func:`deeppruner.optimize.optimize_for_inference`:
    batch norms folded, fused oneDNN convolutions, channels-last, factored cost volumes;
    float32 with a different summation order, so a rounding change can move an integer
    disparity sample by one pixel (measured in benchmarks/NOTES.md).  ``"bf16"`` runs the
    convolutions in bfloat16 (fast on CPUs with AVX512-BF16 or AMX); it changes outputs.
    """
    _check_precision(precision)
    if precision == "exact":
        return model
    import torch

    from .optimize import optimize_for_inference

    on_cpu = next(model.parameters()).device.type == "cpu"
    if precision == "bf16" and on_cpu and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        raise DeepPrunerInputError("--precision bf16: this CPU has no bfloat16 support (needs AVX512-BF16 or AMX); "
                                   "use fp32")
    optimised = optimize_for_inference(model, dtype=torch.bfloat16 if precision == "bf16" else torch.float32)
    optimised.precision = precision
    return optimised


def load_predictor(model: str | None = None, preset: str | None = None, device: str = "cpu",
                   backend: str = "torch", onnx_path: PathLike | None = None,
                   precision: str = "fp32") -> Predictor:
    """A ready predictor for the options ``--model/--preset/--device/--backend/--onnx/--precision``.

    ``precision`` (torch backend only) is one of :data:`PRECISIONS`; see :func:`apply_precision`.
    """
    if backend == "onnxruntime":
        if onnx_path is None:
            raise DeepPrunerInputError("--backend onnxruntime: needs --onnx FILE (see deeppruner export)")
        from .export import OnnxPredictor

        return OnnxPredictor(onnx_path, device=device)
    if backend != "torch":
        raise DeepPrunerInputError(f"--backend: unknown backend {backend!r}; choose torch or onnxruntime")
    _check_precision(precision)
    import torch

    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise DeepPrunerInputError(f"--device {device}: CUDA is not available on this machine")
    from . import load_model

    name, weights = resolve_model(model, preset)
    try:
        net = load_model(name, weights, device=device)
    except DeepPrunerInputError:
        raise
    except ValueError as exc:
        raise DeepPrunerInputError(str(exc).splitlines()[0]) from None
    return TorchPredictor(apply_precision(net, precision))


# --------------------------------------------------------------------------- running

@dataclass
class PairResult:
    """One predicted pair: inputs, HxW float32 outputs and seconds spent in inference."""

    left_path: Path
    right_path: Path
    left_rgb: np.ndarray
    disparity: np.ndarray
    uncertainty: np.ndarray
    seconds: float
    extra: dict[str, Any] = field(default_factory=dict)


def validate_pairs(pairs: Sequence[tuple[Path, Path]], predictor: Predictor,
                   device: str = "cpu") -> None:
    """Check every pair's sizes and memory from headers, before anything is computed."""
    limit = predictor.max_image_size()
    for left, right in pairs:
        ls, rs = peek_image_size(left), peek_image_size(right)
        check_pair_sizes(left, right, ls, rs)
        if ls is None:
            continue
        if limit is not None and (ls[0] > limit[0] or ls[1] > limit[1]):
            raise DeepPrunerInputError(
                f"{left}: image is {ls[1]}x{ls[0]} but the exported model takes at most "
                f"{limit[1]}x{limit[0]} (width x height); export again with a larger --height/--width")
        check_memory(left, predictor.config, ls[0], ls[1], device)


def read_pair(left: PathLike, right: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Both views as HxWx3 uint8 RGB, with size checks naming both files."""
    left_rgb, right_rgb = read_image(left), read_image(right)
    check_pair_sizes(left, right, left_rgb.shape[:2], right_rgb.shape[:2])
    return left_rgb, right_rgb


def predict_pairs(predictor: Predictor, pairs: Iterable[tuple[PathLike, PathLike]],
                  seed: int = 0, progress: bool = False) -> Iterator[PairResult]:
    """Yield a :class:`PairResult` per pair, reading and predicting lazily.

    ``progress`` shows a tqdm bar (on stderr) when there is more than one pair.
    """
    pairs = [(Path(a), Path(b)) for a, b in pairs]
    iterable: Iterable[tuple[Path, Path]] = pairs
    if progress and len(pairs) > 1:
        from tqdm import tqdm

        iterable = tqdm(pairs, desc="predict", unit="pair")
    for left, right in iterable:
        left_rgb, right_rgb = read_pair(left, right)
        start = time.perf_counter()
        disparity, uncertainty = predictor.predict(left_rgb, right_rgb, seed=seed)
        yield PairResult(left, right, left_rgb, disparity, uncertainty, time.perf_counter() - start)


def output_stem(out_dir: PathLike, left_path: PathLike) -> Path:
    """``<out_dir>/<left image stem>``; outputs append ``_disp.png`` and so on."""
    return Path(out_dir) / Path(left_path).stem


@dataclass(frozen=True)
class SaveOptions:
    """What :func:`save_prediction` writes (the ``predict`` flags)."""

    formats: tuple[str, ...] = ("png16",)
    color: bool = False
    uncertainty: bool = False
    calibration: outputs.Calibration | None = None
    ply: bool = False
    ply_binary: bool = True
    max_disp: float = 192.0


def save_prediction(stem: PathLike, result: PairResult, options: SaveOptions) -> list[Path]:
    """Write one pair's outputs next to ``stem``; returns the written paths.

    ============================== ===========================================================
    ``<stem>_disp.png|.pfm|.npy``  disparity in ``options.formats`` (png16 = KITTI x256)
    ``<stem>_disp_color.png``      colour-mapped disparity, 0..max_disp (``color``)
    ``<stem>_unc.png|.pfm|.npy``   confidence-range width, same formats (``uncertainty``)
    ``<stem>_unc_color.png``       colour-mapped uncertainty, 0..max_disp/4 (``uncertainty``)
    ``<stem>_depth.png|.pfm|.npy`` depth in metres (png16: metres x 256), 0 = no depth
                                   (``calibration``)
    ``<stem>.ply``                 coloured point cloud of valid-depth pixels (``ply``)
    ============================== ===========================================================
    """
    stem = str(stem)
    written = outputs.save_disparity(stem + "_disp", result.disparity, options.formats)
    if options.color:
        written.append(outputs.save_colormap(
            stem + "_disp_color.png", outputs.colorize_disparity(result.disparity, options.max_disp)))
    if options.uncertainty:
        written += outputs.save_array(stem + "_unc", result.uncertainty, options.formats)
        written.append(outputs.save_colormap(
            stem + "_unc_color.png", outputs.colorize_uncertainty(result.uncertainty, options.max_disp)))
    calib = options.calibration
    if calib is not None:
        depth = outputs.disparity_to_depth(result.disparity, calib.focal, calib.baseline, calib.doffs)
        written += outputs.save_array(stem + "_depth", depth, options.formats)
        if options.ply:
            points, index = outputs.depth_to_points(depth, calib.focal, calib.cx, calib.cy)
            colors = result.left_rgb.reshape(-1, 3)[index]
            written.append(outputs.write_ply(stem + ".ply", points, colors, binary=options.ply_binary))
    return written


def run_pairs(predictor: Predictor, pairs: Sequence[tuple[Path, Path]], out_dir: PathLike,
              options: SaveOptions, seed: int = 0, device: str = "cpu", progress: bool = True,
              on_result: Callable[[PairResult, list[Path]], None] | None = None) -> list[Path]:
    """Validate all pairs, then predict and save each; returns every written path.

    Output stems must be unique (two left images with one name in different folders would
    overwrite each other), so that is checked first too.
    """
    validate_pairs(pairs, predictor, device)
    stems: dict[Path, Path] = {}
    for left, _ in pairs:
        stem = output_stem(out_dir, left)
        if stem in stems:
            raise DeepPrunerInputError(
                f"{left}: same output name as {stems[stem]}; predict them into separate folders")
        stems[stem] = left
    written: list[Path] = []
    for result in predict_pairs(predictor, pairs, seed=seed, progress=progress):
        os.makedirs(out_dir, exist_ok=True)
        paths = save_prediction(output_stem(out_dir, result.left_path), result, options)
        written += paths
        if on_result is not None:
            on_result(result, paths)
    return written
