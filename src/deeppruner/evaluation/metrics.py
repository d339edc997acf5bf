"""Disparity error metrics and the uncertainty (sparsification) analysis.

All metrics are computed on the valid ground-truth pixels only:

* ``epe``: mean absolute disparity error in pixels (end-point error);
* ``d1``: KITTI outliers in percent - error > 3 px **and** > 5 % of the true disparity;
* ``bad0.5`` ... ``bad4``: percent of pixels with error > 0.5, 1, 2, 3, 4 px.

Regions: ``all`` (every valid pixel), ``noc`` (valid and not occluded), and for KITTI 2015
``fg`` (valid, on a foreground object) and ``bg`` (valid, the rest).  An empty ``all`` region
raises :class:`~deeppruner.errors.DeepPrunerInputError`; an empty sub-region is left out of
the result instead of producing NaN.

The sparsification curve sorts pixels by predicted uncertainty, removes the most uncertain
fraction first and reports the metric on the rest; the oracle curve removes by true error.
AUSE is the area between the two (trapezoidal over the removed fraction, divided by the
fraction range), so 0 means the uncertainty orders errors perfectly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import DeepPrunerInputError

BAD_THRESHOLDS: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0)
METRIC_NAMES: tuple[str, ...] = ("epe", "d1") + tuple(f"bad{t:g}" for t in BAD_THRESHOLDS)

__all__ = [
    "BAD_THRESHOLDS", "METRIC_NAMES", "epe", "d1", "bad_pixel", "outliers", "compute_metrics",
    "aggregate",
    "Sparsification", "sparsification", "error_map_image", "write_error_map",
    "plot_sparsification",
]


def _check_shape(name: str, array: np.ndarray, gt: np.ndarray) -> None:
    """Refuse a per-pixel ``array`` (prediction, uncertainty, mask) of another shape than ``gt``."""
    if array.shape != gt.shape:
        raise DeepPrunerInputError(f"{name} shape {array.shape} does not match ground truth shape {gt.shape}")


def _valid_mask(gt: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Pixels with finite ground truth (and ``valid``, whose shape must match ``gt``)."""
    if valid is None:
        return np.isfinite(gt)
    valid = np.asarray(valid, bool)
    _check_shape("valid mask", valid, gt)
    return valid & np.isfinite(gt)


def _prepare(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_shape("prediction", pred, gt)
    mask = _valid_mask(gt, valid)
    if not mask.any():
        raise DeepPrunerInputError("no valid ground-truth pixels to evaluate (all-invalid mask)")
    p = pred[mask]
    # A non-finite prediction is as wrong as it gets; count it, do not let it poison means.
    err = np.where(np.isfinite(p), np.abs(p - gt[mask]), np.inf)
    return err, gt[mask]


def outliers(err: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """KITTI D1 outlier indicator for absolute errors ``err`` at true disparities ``gt``."""
    return (err > 3.0) & (err > 0.05 * np.abs(gt))


def epe(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean absolute error in pixels over valid pixels (non-finite predictions: error 1e6)."""
    err, _ = _prepare(pred, gt, valid)
    return float(np.minimum(err, 1e6).mean())


def d1(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Percent of valid pixels with error > 3 px and > 5 % of the true disparity."""
    err, g = _prepare(pred, gt, valid)
    return float(100.0 * outliers(err, g).mean())


def bad_pixel(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
              threshold: float = 3.0) -> float:
    """Percent of valid pixels with absolute error > ``threshold`` px."""
    err, _ = _prepare(pred, gt, valid)
    return float(100.0 * (err > threshold).mean())


def _region_metrics(err: np.ndarray, g: np.ndarray) -> dict[str, float]:
    out = {"epe": float(np.minimum(err, 1e6).mean()),
           "d1": float(100.0 * outliers(err, g).mean())}
    for t in BAD_THRESHOLDS:
        out[f"bad{t:g}"] = float(100.0 * (err > t).mean())
    return out


def compute_metrics(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
                    noc: np.ndarray | None = None, fg: np.ndarray | None = None,
                    max_disp: float | None = None) -> dict[str, float]:
    """All metrics of one image, keyed ``"<metric>_<region>"`` (e.g. ``d1_all``, ``epe_noc``).

    ``n_<region>`` holds each region's pixel count (used for pixel-pooled averages).  With
    ``max_disp`` only pixels with true disparity below it count (the SceneFlow convention).
    """
    gt = np.asarray(gt)
    base = np.isfinite(gt) if valid is None else (np.asarray(valid, bool) & np.isfinite(gt))
    if max_disp is not None:
        base = base & (np.nan_to_num(gt, nan=np.inf) < max_disp)
    regions: dict[str, np.ndarray] = {"all": base}
    if noc is not None:
        regions["noc"] = base & np.asarray(noc, bool)
    if fg is not None:
        fg_mask = np.asarray(fg, bool)
        regions["fg"] = base & fg_mask
        regions["bg"] = base & ~fg_mask
    out: dict[str, float] = {}
    for region, mask in regions.items():
        if region != "all" and not mask.any():
            continue
        err, g = _prepare(pred, gt, mask)
        for key, value in _region_metrics(err, g).items():
            out[f"{key}_{region}"] = value
        out[f"n_{region}"] = int(mask.sum())
    return out


def aggregate(per_image: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Average per-image metric dicts two ways.

    ``mean``: the plain mean over images that have the metric; ``pooled``: weighted by each
    image's pixel count in that region (as if all pixels were one image, KITTI's convention);
    ``count``: how many images each metric covers (a ``noc`` metric misses the images without
    non-occluded ground truth, so its mean may cover fewer images than ``all``).
    """
    if not per_image:
        raise DeepPrunerInputError("no images were evaluated")
    keys = sorted({k for m in per_image for k in m if not k.startswith("n_")})
    mean, pooled, count = {}, {}, {}
    for key in keys:
        region = key.rsplit("_", 1)[1]
        vals = [(m[key], m.get(f"n_{region}", 1)) for m in per_image if key in m]
        mean[key] = float(np.mean([v for v, _ in vals]))
        weight = float(sum(n for _, n in vals))
        pooled[key] = float(sum(v * n for v, n in vals) / weight)
        count[key] = len(vals)
    return {"mean": mean, "pooled": pooled, "count": count}


# --------------------------------------------------------------------------- sparsification

@dataclass
class Sparsification:
    """A sparsification curve, its oracle and AUSE for one ``metric`` (``epe`` or ``d1``)."""

    metric: str
    fractions: np.ndarray
    curve: np.ndarray
    oracle: np.ndarray
    ause: float
    extra: dict = field(default_factory=dict)

    def reduction_at(self, fraction: float) -> float:
        """Percent by which removing ``fraction`` of pixels lowers the metric (interpolated)."""
        start = float(self.curve[0])
        if start == 0.0:
            return 0.0
        value = float(np.interp(fraction, self.fractions, self.curve))
        return 100.0 * (start - value) / start

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {"metric": self.metric, "fractions": self.fractions.tolist(),
                "curve": self.curve.tolist(), "oracle": self.oracle.tolist(),
                "ause": self.ause}


def _kept_means(values_sorted: np.ndarray, keep_counts: np.ndarray) -> np.ndarray:
    csum = np.concatenate([[0.0], np.cumsum(values_sorted)])
    return csum[keep_counts] / keep_counts


def sparsification(pred: np.ndarray, gt: np.ndarray, uncertainty: np.ndarray,
                   valid: np.ndarray | None = None, metric: str = "epe",
                   fractions: Iterable[float] | None = None) -> Sparsification:
    """Sparsification and oracle curves of ``metric`` over removed fractions of pixels.

    The default fractions are 0, 0.02, ..., 0.98.  At every fraction at least one pixel is
    kept.  Ties in uncertainty keep their pixel order (stable sort), so results are
    deterministic.
    """
    if metric not in ("epe", "d1"):
        raise DeepPrunerInputError(f"sparsification metric must be 'epe' or 'd1', got {metric!r}")
    gt = np.asarray(gt, dtype=np.float64)
    unc = np.asarray(uncertainty, dtype=np.float64)
    _check_shape("uncertainty", unc, gt)
    mask = _valid_mask(gt, valid)
    err, g = _prepare(pred, gt, mask)
    u = np.nan_to_num(unc[mask], nan=np.inf)  # unknown uncertainty = most uncertain
    values = (np.minimum(err, 1e6) if metric == "epe"
              else 100.0 * outliers(err, g).astype(np.float64))
    fr = np.asarray(np.arange(0.0, 1.0, 0.02) if fractions is None else list(fractions),
                    dtype=np.float64)
    if fr.size == 0 or fr.min() < 0 or fr.max() >= 1:
        raise DeepPrunerInputError("sparsification fractions must lie in [0, 1)")
    n = values.size
    keep = np.clip(np.round((1.0 - fr) * n).astype(np.int64), 1, n)
    by_unc = values[np.argsort(u, kind="stable")]  # most certain first
    # Oracle removes by true error; D1 ties are broken by the error size.
    by_err = values[np.lexsort((err, values))]
    curve = _kept_means(by_unc, keep)
    oracle = _kept_means(by_err, keep)
    if fr.size > 1:
        span = float(fr[-1] - fr[0])
        ause = float(np.trapezoid(curve - oracle, fr) / span)
    else:
        ause = float(curve[0] - oracle[0])
    return Sparsification(metric, fr, curve, oracle, ause, {"pixels": int(n)})


# --------------------------------------------------------------------------- images & plots

# Error bins in pixels and their colours: dark blue (tiny error) to dark red (huge error).
_ERROR_BINS = np.array([0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 16.0, 32.0])
_ERROR_COLOURS = np.array([
    [49, 54, 149], [69, 117, 180], [116, 173, 209], [171, 217, 233], [224, 243, 248],
    [254, 224, 144], [253, 174, 97], [244, 109, 67], [215, 48, 39], [165, 0, 38]], np.uint8)


def error_map_image(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None
                    ) -> np.ndarray:
    """Colour-coded absolute error (HxWx3 uint8); pixels without ground truth are black.

    Ten colours, dark blue to dark red, for errors in [0, 0.25), [0.25, 0.5), [0.5, 1), [1, 2),
    [2, 3), [3, 5), [5, 8), [8, 16), [16, 32) and >= 32 px (non-finite predictions: the last);
    the warm half is the errors above KITTI's 3 px outlier threshold.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    mask = np.isfinite(gt) if valid is None else (np.asarray(valid, bool) & np.isfinite(gt))
    err = np.abs(np.nan_to_num(pred, nan=1e6, posinf=1e6, neginf=1e6) - np.nan_to_num(gt))
    idx = np.clip(np.searchsorted(_ERROR_BINS, err, side="right") - 1, 0, len(_ERROR_BINS) - 1)
    out = _ERROR_COLOURS[idx]
    out[~mask] = 0
    return out


def write_error_map(path: str | os.PathLike[str], pred: np.ndarray, gt: np.ndarray,
                    valid: np.ndarray | None = None) -> None:
    """Write :func:`error_map_image` as an image file."""
    from ..io import write_image

    write_image(path, error_map_image(pred, gt, valid))


def plot_sparsification(curves: Sparsification | Sequence[Sparsification],
                        path: str | os.PathLike[str], labels: Sequence[str] | None = None
                        ) -> None:
    """Plot sparsification and oracle curves to an image file (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError:
        raise DeepPrunerInputError(
            "plotting needs matplotlib (pip install 'deeppruner[plot]')") from None
    from ..io import atomic_write

    items = [curves] if isinstance(curves, Sparsification) else list(curves)
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    for i, s in enumerate(items):
        label = labels[i] if labels else s.metric
        line, = ax.plot(100 * s.fractions, s.curve, label=f"{label} (AUSE {s.ause:.3g})")
        ax.plot(100 * s.fractions, s.oracle, "--", color=line.get_color(),
                label=f"{label} oracle")
    ax.set_xlabel("pixels removed (%), most uncertain first")
    ax.set_ylabel(items[0].metric.upper() + (" (%)" if items[0].metric == "d1" else " (px)"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".") or "png"
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format=suffix)
    plt.close(fig)
