"""Batch inference on a Ray cluster (``deeppruner predict --ray``) and ``--skip-existing``.

The pairs go through a Ray Data pipeline of three stages:

1. **read** (Ray tasks): :func:`deeppruner.inference.pairs.read_pair`, the reader of the local run;
2. **predict** (``--ray-workers`` actors, each holding one model, loaded once by
   :func:`deeppruner.inference.loading.load_predictor`; one GPU per actor with ``--device cuda``):
   the same predictor, same seed;
3. **write** (Ray tasks): :func:`deeppruner.inference.running.write_result`, the writer of the
   local run, under the same names in the same folder.

So the files, their names and their contents equal a local ``deeppruner predict``.  All
pairs are checked (sizes from headers, memory, unique output names) on the driver before
the cluster is used, exactly as :func:`deeppruner.inference.run_pairs` does.

On a real cluster every node must have ``deeppruner`` installed and see the input and output
folders at the same paths (a shared file system): reads and writes happen on the nodes.
Writes are atomic (temporary file + rename), so after a crash ``--skip-existing`` redoes only
the pairs whose outputs are not all there (:func:`pending_pairs`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from .loading import load_predictor
from .pairs import read_pair
from .predictor import DEFAULT_FILTER, Predictor
from .running import PairResult, SaveOptions, check_run, output_stem, write_result

__all__ = ["expected_outputs", "pending_pairs", "run_pairs_ray", "LOCAL"]

LOCAL = "local"
"""``--ray`` without an address: start a small local cluster."""

_SUFFIX = {"png16": ".png", "pfm": ".pfm", "npy": ".npy"}


def expected_outputs(stem: Path | str, options: SaveOptions) -> list[Path]:
    """The files :func:`deeppruner.inference.running.save_prediction` writes for ``stem`` and ``options``."""
    stem = str(stem)
    names = [stem + "_disp" + _SUFFIX[f] for f in options.formats]
    if options.color:
        names.append(stem + "_disp_color.png")
    if options.uncertainty:
        names += [stem + "_unc" + _SUFFIX[f] for f in options.formats] + [stem + "_unc_color.png"]
    if options.calibration is not None:
        names += [stem + "_depth" + _SUFFIX[f] for f in options.formats]
        if options.ply:
            names.append(stem + ".ply")
    return [Path(n) for n in names]


def pending_pairs(pairs: Sequence[tuple[Path, Path]], out_dir: Path | str,
                  options: SaveOptions) -> list[tuple[Path, Path]]:
    """The pairs whose outputs are not all present in ``out_dir`` (for ``--skip-existing``)."""
    return [(left, right) for left, right in pairs
            if not all(p.is_file() for p in expected_outputs(output_stem(out_dir, left), options))]


# --------------------------------------------------------------------------- Ray stages

def _read_row(row: dict[str, Any]) -> dict[str, Any]:
    left, right = read_pair(row["left"], row["right"])
    return {"left": row["left"], "right": row["right"], "left_rgb": left, "right_rgb": right}


class _PredictActor:
    """A Ray Data actor holding one model; predicts one pair per call."""

    def __init__(self, model: str | None, preset: str | None, device: str, backend: str,
                 onnx: str | None, precision: str, seed: int, random_weights: bool = False,
                 filter: str = DEFAULT_FILTER, align: str = "auto",  # noqa: A002 - the --filter option
                 scale: float | str = "auto", planes: str = "auto") -> None:
        self.predictor = load_predictor(model, preset, device, backend, onnx, precision,
                                        random_weights=random_weights, filter=filter, align=align, scale=scale,
                                        planes=planes)
        self.seed = seed

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out: dict[str, list[Any]] = {"left": [], "right": [], "left_rgb": [], "disparity": [],
                                     "uncertainty": [], "seconds": []}
        for i in range(len(batch["left"])):
            start = time.perf_counter()
            disparity, uncertainty = self.predictor.predict(batch["left_rgb"][i], batch["right_rgb"][i],
                                                            seed=self.seed)
            out["seconds"].append(time.perf_counter() - start)
            out["left"].append(batch["left"][i])
            out["right"].append(batch["right"][i])
            out["left_rgb"].append(np.asarray(batch["left_rgb"][i]))
            out["disparity"].append(disparity)
            out["uncertainty"].append(uncertainty)
        return {k: np.stack(v) if k in ("left_rgb", "disparity", "uncertainty") else np.array(v)
                for k, v in out.items()}


class _Writer:
    """Ray Data stage writing one pair's outputs with the local run's writer."""

    def __init__(self, out_dir: str, options: SaveOptions) -> None:
        self.out_dir, self.options = out_dir, options

    def __call__(self, row: dict[str, Any]) -> dict[str, Any]:
        result = PairResult(Path(row["left"]), Path(row["right"]), np.asarray(row["left_rgb"]),
                            np.asarray(row["disparity"], dtype=np.float32),
                            np.asarray(row["uncertainty"], dtype=np.float32), float(row["seconds"]))
        paths = write_result(self.out_dir, result, self.options)
        return {"left": row["left"], "written": json.dumps([str(p) for p in paths]),
                "seconds": float(row["seconds"])}


# --------------------------------------------------------------------------- driver

def run_pairs_ray(pairs: Sequence[tuple[Path, Path]], out_dir: Path | str, options: SaveOptions,
                  checker: Predictor, *, model: str | None = None, preset: str | None = None,
                  device: str = "cpu", backend: str = "torch", onnx: str | None = None,
                  precision: str = "fp32", seed: int = 0, workers: int = 1,
                  address: str | None = LOCAL, progress: bool = True,
                  random_weights: bool = False, filter: str = DEFAULT_FILTER,  # noqa: A002
                  align: str = "auto", scale: float | str = "auto", planes: str = "auto") -> list[Path]:
    """Predict and save ``pairs`` on Ray; returns the written paths (like ``run_pairs``).

    ``checker`` is a predictor used on the driver only to validate the pairs (its config);
    the actors load their own from ``model``/``preset``/``device``/``backend``/``onnx``/
    ``precision``/``filter``/``align``/``scale``/``planes``.  ``address`` of :data:`LOCAL` (or None) starts a local cluster of 2 CPUs;
    anything else (``auto``, ``ray://head:10001``, ``head:6379``) joins that cluster.
    """
    if workers < 1:
        raise DeepPrunerInputError(f"--ray-workers: must be at least 1, got {workers}")
    check_run(pairs, checker, device if not str(device).startswith("cuda") else "cpu", out_dir, options)
    if not pairs:
        return []
    try:
        import ray
        import ray.data
    except ModuleNotFoundError as exc:
        raise DeepPrunerInputError(
            f"--ray: needs the 'distributed' extra (missing module {exc.name}); "
            "pip install 'deeppruner[distributed]'") from None

    started_here = False
    if not ray.is_initialized():
        try:
            if address in (None, LOCAL):
                ray.init(num_cpus=2, include_dashboard=False, object_store_memory=256 * 2 ** 20,
                         log_to_driver=False, configure_logging=False)
            else:
                ray.init(address=address, include_dashboard=False, log_to_driver=False)
        except ConnectionError as exc:
            raise DeepPrunerInputError(f"--ray {address}: cannot connect to the cluster "
                                       f"({str(exc).splitlines()[0]})") from None
        started_here = True
    try:
        ctx = ray.data.DataContext.get_current()
        ctx.enable_progress_bars = progress
        ctx.print_on_execution_start = False
        out_dir = str(Path(out_dir).resolve())
        items = [{"left": str(Path(l).resolve()), "right": str(Path(r).resolve())} for l, r in pairs]
        gpus = 1 if str(device).startswith("cuda") else 0
        ds = ray.data.from_items(items, override_num_blocks=len(items))
        ds = ds.map(_read_row)
        ds = ds.map_batches(_PredictActor, batch_size=1, batch_format="numpy", concurrency=workers,
                            num_gpus=gpus, num_cpus=0 if gpus else 1,
                            fn_constructor_kwargs=dict(model=model, preset=preset, device=device,
                                                       backend=backend, onnx=onnx,
                                                       precision=precision, seed=seed,
                                                       random_weights=random_weights,
                                                       filter=filter, align=align, scale=scale,
                                                       planes=planes))
        ds = ds.map(_Writer(out_dir, options))
        written: list[Path] = []
        rows = ds.iter_rows()
        if progress:
            from tqdm import tqdm

            rows = tqdm(rows, total=len(items), desc="predict (ray)", unit="pair")
        for row in rows:
            written += [Path(p) for p in json.loads(row["written"])]
        return written
    finally:
        if started_here:
            ray.shutdown()
