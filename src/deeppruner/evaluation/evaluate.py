"""Evaluate any disparity predictor on a stereo dataset.

:func:`evaluate` takes a callable ``predict_fn(left, right) -> (disparity, uncertainty)``
(uint8 HxWx3 in, float32 HxW out; ``uncertainty`` may be ``None``) so it works with
``load_model(...).predict`` as well as with any other method or a test double.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..errors import DeepPrunerInputError
from .metrics import Sparsification, aggregate, compute_metrics, sparsification, write_error_map

PredictFn = Callable[[np.ndarray, np.ndarray], Any]

#: Removed fractions at which the report states how much the uncertainty lowers the error.
REPORT_FRACTIONS: tuple[float, ...] = (0.02, 0.06, 0.1, 0.2)


def _split_prediction(result: Any, name: str, shape: tuple[int, int]
                      ) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(result, tuple) and len(result) == 2:
        disp, unc = result
    else:
        disp, unc = result, None
    disp = np.asarray(disp, dtype=np.float32)
    if disp.shape != shape:
        raise DeepPrunerInputError(
            f"{name}: prediction has shape {disp.shape}, ground truth {shape}")
    if unc is not None:
        unc = np.asarray(unc, dtype=np.float32)
        if unc.shape != shape:
            raise DeepPrunerInputError(
                f"{name}: uncertainty has shape {unc.shape}, ground truth {shape}")
    return disp, unc


def evaluate(predict_fn: PredictFn, dataset: Sequence[Any], *, limit: int | None = None,
             max_disp: float | None = None, progress: bool = True,
             error_map_dir: str | os.PathLike[str] | None = None,
             dataset_name: str | None = None) -> dict[str, Any]:
    """Run ``predict_fn`` on each sample and return a JSON-ready report.

    The report holds ``per_image`` entries (name, size, seconds, metrics), the ``mean`` (over
    images) and ``pooled`` (over pixels) averages, runtime statistics, and - when the predictor
    returns uncertainties - the image-averaged sparsification curves for EPE and D1 with their
    oracles, AUSE and the relative error reduction at :data:`REPORT_FRACTIONS`.
    ``max_disp`` restricts evaluation to true disparities below it.  Images whose ground truth
    is entirely invalid are skipped and listed under ``skipped``.  ``metric_counts`` gives the
    number of images behind each mean; ``regions_missing`` lists, per region (``noc``, ``fg``,
    ``bg``) that some but not all images have, the images without it, and the summary says so.
    """
    from tqdm import tqdm

    n = len(dataset) if limit is None else min(len(dataset), max(0, int(limit)))
    if n == 0:
        raise DeepPrunerInputError(
            f"{dataset_name or getattr(dataset, 'name', 'dataset')}: no samples to evaluate")
    if error_map_dir is not None:
        Path(error_map_dir).mkdir(parents=True, exist_ok=True)
    per_image: list[dict[str, Any]] = []
    skipped: list[str] = []
    curves: dict[str, list[Any]] = {"epe": [], "d1": []}
    bar = tqdm(range(n), desc="evaluate", unit="pair", disable=not progress, dynamic_ncols=True)
    for i in bar:
        sample = dataset[i]
        valid = sample.valid & np.isfinite(sample.disparity)
        if max_disp is not None:
            valid &= sample.disparity < max_disp
        if not valid.any():
            skipped.append(sample.name)
            continue
        start = time.perf_counter()
        result = predict_fn(sample.left, sample.right)
        seconds = time.perf_counter() - start
        disp, unc = _split_prediction(result, sample.name, sample.disparity.shape)
        metrics = compute_metrics(disp, sample.disparity, valid, noc=sample.extra.get("noc"),
                                  fg=sample.extra.get("fg"))
        entry: dict[str, Any] = {"name": sample.name, "height": int(disp.shape[0]),
                                 "width": int(disp.shape[1]), "seconds": seconds,
                                 "metrics": metrics}
        if unc is not None:
            for metric in curves:
                s = sparsification(disp, sample.disparity, unc, valid, metric=metric)
                curves[metric].append(s)
                entry[f"ause_{metric}"] = s.ause
        per_image.append(entry)
        if error_map_dir is not None:
            safe = sample.name.replace("/", "_").replace("\\", "_")
            write_error_map(Path(error_map_dir) / f"{safe}_error.png", disp,
                            sample.disparity, valid)
        bar.set_postfix(epe=f"{metrics['epe_all']:.3f}", d1=f"{metrics['d1_all']:.2f}")
    bar.close()
    if not per_image:
        raise DeepPrunerInputError(
            f"{dataset_name or getattr(dataset, 'name', 'dataset')}: none of the {n} samples "
            "has valid ground truth")
    averages = aggregate([e["metrics"] for e in per_image])
    times = np.array([e["seconds"] for e in per_image])
    report: dict[str, Any] = {
        "dataset": dataset_name or getattr(dataset, "name", type(dataset).__name__),
        "count": len(per_image),
        "max_disp": max_disp,
        "mean": averages["mean"],
        "pooled": averages["pooled"],
        "metric_counts": averages["count"],
        "regions_missing": {region: [e["name"] for e in per_image if f"epe_{region}" not in e["metrics"]]
                            for region in ("noc", "bg", "fg")
                            if any(f"epe_{region}" in e["metrics"] for e in per_image)
                            and not all(f"epe_{region}" in e["metrics"] for e in per_image)},
        "runtime": {"mean_s": float(times.mean()), "median_s": float(np.median(times)),
                    "total_s": float(times.sum())},
        "per_image": per_image,
        "skipped": skipped,
    }
    if curves["epe"]:
        report["sparsification"] = {m: _mean_curve(c) for m, c in curves.items()}
    return report


def _mean_curve(items: list[Sparsification]) -> dict[str, Any]:
    mean = Sparsification(items[0].metric, items[0].fractions,
                          np.mean([s.curve for s in items], axis=0),
                          np.mean([s.oracle for s in items], axis=0),
                          float(np.mean([s.ause for s in items])))
    out = mean.to_dict()
    out["reduction_percent_at"] = {f"{f:g}": mean.reduction_at(f) for f in REPORT_FRACTIONS}
    return out


def summary_lines(report: dict[str, Any]) -> list[str]:
    """A short human-readable summary of an :func:`evaluate` report."""
    mean = report["mean"]
    counts = report.get("metric_counts", {})
    lines = [f"{report['dataset']}: {report['count']} pairs, "
             f"{report['runtime']['mean_s'] * 1000:.0f} ms/pair"]
    for region in ("all", "noc", "bg", "fg"):
        if f"epe_{region}" in mean:
            n = counts.get(f"epe_{region}", report["count"])
            lines.append(f"  {region:>3}: EPE {mean[f'epe_{region}']:.3f} px  "
                         f"D1 {mean[f'd1_{region}']:.2f} %  "
                         f"bad1 {mean[f'bad1_{region}']:.2f} %  "
                         f"bad3 {mean[f'bad3_{region}']:.2f} %"
                         + (f"  (only {n} of {report['count']} pairs have {region} ground truth)"
                            if n != report["count"] else ""))
    sp = report.get("sparsification")
    if sp:
        for metric in ("epe", "d1"):
            red = sp[metric]["reduction_percent_at"]
            lines.append(f"  uncertainty ({metric.upper()}): AUSE {sp[metric]['ause']:.3f}; "
                         f"removing 6 % of pixels lowers {metric.upper()} by {red['0.06']:.1f} %")
    if report.get("skipped"):
        lines.append(f"  skipped (no valid ground truth): {len(report['skipped'])}")
    if report.get("vertically_misaligned_pairs"):
        lines.append(f"  vertically misaligned (predicted again from resampled rows): "
                     f"{report['vertically_misaligned_pairs']} pairs")
    if report.get("downscaled_pairs"):
        lines.append(f"  shrunk by --scale auto (disparities beyond the networks' reach): "
                     f"{report['downscaled_pairs']} pairs")
    return lines


def write_report(path: str | os.PathLike[str], report: dict[str, Any]) -> None:
    """Write the report as indented JSON (atomically)."""
    from ..io import atomic_write

    with atomic_write(path) as tmp:
        tmp.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8")
