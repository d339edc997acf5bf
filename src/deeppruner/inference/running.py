"""Predicting pairs and saving each one's outputs (the library behind ``deeppruner predict``).

**Output names** (:func:`output_stem`): ``<OUT_DIR>/<left stem>_disp.png`` etc.; see
:func:`save_prediction` for the full list.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from ..io import PathLike
from . import outputs
from .pairs import read_pair, validate_pairs
from .predictor import Predictor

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


def predict_pairs(predictor: Predictor, pairs: Iterable[tuple[PathLike, PathLike]],
                  seed: int = 0, progress: bool = False) -> Iterator[PairResult]:
    """Yield a :class:`PairResult` per pair, reading and predicting lazily.

    ``progress`` shows a tqdm bar (on stderr) when there is more than one pair.  A
    :class:`~deeppruner.inference.notes.PredictionNote` from the predictor is issued
    again with the left image's path in front, so that a run over many pairs says which one.
    """
    from .notes import prediction_notes

    pairs = [(Path(a), Path(b)) for a, b in pairs]
    iterable: Iterable[tuple[Path, Path]] = pairs
    if progress and len(pairs) > 1:
        from tqdm import tqdm

        iterable = tqdm(pairs, desc="predict", unit="pair")
    for left, right in iterable:
        left_rgb, right_rgb = read_pair(left, right)
        start = time.perf_counter()
        with prediction_notes() as notes:
            disparity, uncertainty = predictor.predict(left_rgb, right_rgb, seed=seed)
        for note in notes:
            warnings.warn(type(note)(f"{left}: {note}"), stacklevel=2)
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
    stretch_color: bool = False

    def color_top(self, disparity: np.ndarray) -> float:
        """The colour maps' top for this disparity map: ``max_disp``, or with ``stretch_color``
        the map's 99.5th percentile where that lies above it (a pair ``--scale auto`` shrank
        reaches past the networks' 192 px, which a fixed top would show as one colour)."""
        if not self.stretch_color:
            return self.max_disp
        finite = disparity[np.isfinite(disparity)]
        return max(self.max_disp, float(np.percentile(finite, 99.5))) if finite.size else self.max_disp


def save_prediction(stem: PathLike, result: PairResult, options: SaveOptions) -> list[Path]:
    """Write one pair's outputs next to ``stem``; returns the written paths.

    ============================== ===========================================================
    ``<stem>_disp.png|.pfm|.npy``  disparity in ``options.formats`` (png16 = KITTI x256)
    ``<stem>_disp_color.png``      colour-mapped disparity, 0..max_disp (``color``; see
                                   :meth:`SaveOptions.color_top`)
    ``<stem>_unc.png|.pfm|.npy``   uncertainty (px), same formats (``uncertainty``)
    ``<stem>_unc_color.png``       colour-mapped uncertainty, 0..max_disp/4 (``uncertainty``)
    ``<stem>_depth.png|.pfm|.npy`` depth in the baseline's unit (metres with a calibration
                                   file); png16: millimetres (value / 1000 = metres, at most
                                   65.535, deeper pixels are 0 with a warning), 0 = no depth
                                   (``calibration``)
    ``<stem>.ply``                 coloured point cloud of valid-depth pixels (``ply``)
    ============================== ===========================================================

    Each file is written atomically; if one fails (disk full), the pair's files already
    written are removed too, so a pair's outputs are all there or none.
    """
    stem = str(stem)
    written: list[Path] = []
    try:
        for fmt in options.formats:
            written += outputs.save_disparity(stem + "_disp", result.disparity, (fmt,))
        top = options.color_top(result.disparity) if options.color or options.uncertainty else None
        if options.color:
            written.append(outputs.save_colormap(
                stem + "_disp_color.png", outputs.colorize_disparity(result.disparity, top)))
        if options.uncertainty:
            for fmt in options.formats:
                written += outputs.save_array(stem + "_unc", result.uncertainty, (fmt,))
            written.append(outputs.save_colormap(
                stem + "_unc_color.png", outputs.colorize_uncertainty(result.uncertainty, top)))
        calib = options.calibration
        if calib is not None:
            depth = outputs.disparity_to_depth(result.disparity, calib.focal, calib.baseline, calib.doffs)
            for fmt in options.formats:
                written += outputs.save_depth(stem + "_depth", depth, (fmt,))
            if options.ply:
                points, index = outputs.depth_to_points(depth, calib.focal, calib.cx, calib.cy)
                colors = result.left_rgb.reshape(-1, 3)[index]
                written.append(outputs.write_ply(stem + ".ply", points, colors, binary=options.ply_binary))
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return written


def check_output_names(pairs: Sequence[tuple[Path, Path]], out_dir: PathLike) -> None:
    """Refuse pairs whose outputs would share a name in ``out_dir``.

    Two left images with one name in different folders would overwrite each other's files.
    """
    stems: dict[Path, Path] = {}
    for left, _ in pairs:
        stem = output_stem(out_dir, left)
        if stem in stems:
            raise DeepPrunerInputError(
                f"{left}: same output name as {stems[stem]}; predict them into separate folders")
        stems[stem] = left


def write_result(out_dir: PathLike, result: PairResult, options: SaveOptions) -> list[Path]:
    """Save one pair's outputs under :func:`output_stem` in ``out_dir`` (created if missing).

    Returns the written paths (:func:`save_prediction`).
    """
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise DeepPrunerInputError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    return save_prediction(output_stem(out_dir, result.left_path), result, options)


def check_run(pairs: Sequence[tuple[Path, Path]], predictor: Predictor, device: str, out_dir: PathLike,
              options: SaveOptions) -> None:
    """Every check a run makes before its first output: the pairs, the calibration's image size, unique names."""
    validate_pairs(pairs, predictor, device)
    if options.calibration is not None:
        from ..io import image_size

        for left, _ in pairs:  # headers only: validate_pairs has read them without error
            options.calibration.check_image(left, *image_size(left))
    check_output_names(pairs, out_dir)


def run_pairs(predictor: Predictor, pairs: Sequence[tuple[Path, Path]], out_dir: PathLike,
              options: SaveOptions, seed: int = 0, device: str = "cpu", progress: bool = True,
              on_result: Callable[[PairResult, list[Path]], None] | None = None) -> list[Path]:
    """Validate all pairs, then predict and save each; returns every written path.

    Output stems must be unique (:func:`check_output_names`), so that is checked first too
    (:func:`check_run`).
    """
    check_run(pairs, predictor, device, out_dir, options)
    written: list[Path] = []
    for result in predict_pairs(predictor, pairs, seed=seed, progress=progress):
        paths = write_result(out_dir, result, options)
        written += paths
        if on_result is not None:
            on_result(result, paths)
    return written
