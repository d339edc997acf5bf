"""The one-command demo: the default model on the stereo pair shipped in ``deeppruner/assets``.

The shipped pair (``demo_left.png``, ``demo_right.png``, 320x640) and its exact ground truth
(``demo_disp_gt.png``, KITTI uint16 encoding) were made by :func:`generate_demo_assets` with
:func:`deeppruner.data.synthetic.generate_pair` (seed 7): a slanted background with textured
objects, rendered so that ``left(x) == right(x - d(x))``.  The ground truth is stored as a
16-bit PNG (1/256 px steps) rather than PFM to keep the three files under 1 MB.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..io import PathLike, write_image, write_kitti_disparity
from ..network.config import DEFAULT_MODEL
from .predictor import DEFAULT_FILTER

__all__ = ["DEMO_SIZE", "DemoReport", "demo_asset_paths",
           "generate_demo_assets", "run_demo"]

DEMO_SIZE = (320, 640)
DEMO_SEED = 7
_NAMES = {"left": "demo_left.png", "right": "demo_right.png", "gt": "demo_disp_gt.png"}


def demo_asset_paths() -> dict[str, Path]:
    """Paths of the shipped demo files: keys ``left``, ``right``, ``gt``."""
    folder = Path(str(resources.files("deeppruner") / "assets"))
    return {k: folder / v for k, v in _NAMES.items()}


def generate_demo_assets(folder: PathLike, seed: int = DEMO_SEED,
                         size: tuple[int, int] = DEMO_SIZE) -> dict[str, Path]:
    """Write the demo pair and ground truth into ``folder`` (how the shipped files were made).

    The shipped pair is synthetic generator version 1; the version is pinned so that a newer
    default generator does not change the demo.
    """
    from ..data.synthetic import generate_pair

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sample = generate_pair(seed=seed, size=size, version=1)
    paths = {k: folder / v for k, v in _NAMES.items()}
    write_image(paths["left"], sample.left)
    write_image(paths["right"], sample.right)
    write_kitti_disparity(paths["gt"], sample.disparity)
    return paths


@dataclass
class DemoReport:
    """Timings (seconds), written files, weights description and the map of one demo run.

    ``disparity`` is the predicted HxW float32 map and ``ground_truth`` the shipped exact
    disparity (KITTI 16-bit PNG) it can be scored against, or None if it is missing; the
    command (:mod:`deeppruner.cli.demo`) prints the EPE and D1 with
    :mod:`deeppruner.evaluation.metrics`.
    """

    timings: dict[str, float]
    paths: list[Path]
    weights_source: str
    trained: bool
    disparity: Any = None
    ground_truth: Path | None = None
    size: tuple[int, int] = DEMO_SIZE
    notes: list[str] = field(default_factory=list)
    precision: str = "exact"
    filter: str = "none"


def run_demo(out_dir: PathLike, model: str = DEFAULT_MODEL, device: str = "cpu",
             precision: str = "auto", filter: str = DEFAULT_FILTER,  # noqa: A002
             align: str = "auto", scale: float | str = "auto", planes: str = "auto") -> DemoReport:
    """Run ``model`` (a preset or ``+``-joined presets, as ``predict --model`` takes them) on the
    shipped pair and write disparity, colour and uncertainty.

    ``precision`` is one of :data:`deeppruner.inference.precision.PRECISIONS` (``auto``:
    :func:`~deeppruner.inference.precision.resolve_precision`; the report says which ran).
    ``filter`` is one of :data:`~deeppruner.inference.predictor.FILTERS` (``auto``, the default as
    for ``predict``: :func:`~deeppruner.inference.loading.resolve_filter`; the report says which ran; ``planes`` as ``--planes``).  A preset without shipped weights runs with
    seeded random ones (``DemoReport.trained`` is then False).

    Writes ``demo_disp.png`` (KITTI uint16), ``demo_disp.pfm``, ``demo_disp_color.png``,
    ``demo_unc.png``, ``demo_unc.pfm`` and ``demo_unc_color.png`` into ``out_dir``.
    """
    from ..network.model import default_weights_path
    from .combine import split_model_spec
    from .loading import load_predictor
    from .pairs import read_pair
    from .running import PairResult, SaveOptions, save_prediction

    assets = demo_asset_paths()
    timings: dict[str, float] = {}
    start = time.perf_counter()
    # Without shipped weights the demo still runs, and says so loudly (DemoReport.trained).
    parts = split_model_spec(model)
    if all(default_weights_path(p) is not None for p in parts):
        predictor = load_predictor(model, device=device, precision=precision, filter=filter, align=align,
                                   scale=scale, planes=planes)
    else:
        predictor = load_predictor(parts[0], device=device, precision=precision, random_weights=True,
                                   filter=filter, align=align, scale=scale, planes=planes)
    timings["load"] = time.perf_counter() - start
    left, right = read_pair(assets["left"], assets["right"])
    start = time.perf_counter()
    disparity, uncertainty = predictor.predict(left, right)
    timings["inference"] = time.perf_counter() - start
    start = time.perf_counter()
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    options = SaveOptions(formats=("png16", "pfm"), color=True, uncertainty=True,
                          max_disp=float(predictor.config.max_disp))
    result = PairResult(assets["left"], assets["right"], left, disparity, uncertainty,
                        timings["inference"])
    paths = save_prediction(Path(out_dir) / "demo", result, options)
    timings["writing"] = time.perf_counter() - start
    source = predictor.weights_source
    return DemoReport(timings, paths, source, trained=source != "random initialisation",
                      disparity=disparity, ground_truth=assets["gt"] if assets["gt"].is_file() else None,
                      size=left.shape[:2], precision=predictor.precision,
                      filter=predictor.filter_name)

