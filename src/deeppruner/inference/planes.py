"""Robust planes over the weakly textured regions of a disparity map (``--planes``).

Where the left image has almost no texture (a painted wall, a floor, a table top) no matcher
can tell one disparity from its neighbour's, and a network's map there is noisy or tilted by a
few pixels (``benchmarks/NOTES_train.md``, 2026-12-25: on the version-2 validation set such
surfaces are 40 % of the pixels and hold about 60 % of the fused default's bad-2 points).  Such
surfaces are mostly planar, and their map is still right *on average*.  So, as segment-based
classical matchers do, this stage

1. cuts the left image into *flat segments*: 4-connected regions of pixels whose every link to
   a neighbour changes the (lightly smoothed) colour by less than ``edge_threshold`` grey
   levels, or by less than ``noise_threshold`` times the image's noise (:func:`noise_level`)
   where that is more (:func:`flat_segments`; textured pixels belong to none);
2. fits, in each segment of at least ``min_area`` of the image, a plane ``d = a x + b y + c`` to
   the map by RANSAC (:func:`fit_plane`), on the segment's pixels whose match lies inside the
   right image (the others were never matched, only guessed from their surroundings), and
3. where at least ``min_inliers`` of those pixels lie within ``inlier_threshold`` px of that
   plane, fits up to ``max_planes - 1`` more planes to the pixels no plane holds yet, each
   kept if it holds ``min_extra_inliers`` of the segment, and
4. moves every pixel of the segment onto the plane nearest its value (:func:`refine_with_planes`).

A segment the map does not support as a plane (a curved surface) fails step 3 and is left as
it was.  The second plane is for a segment that runs over a crease between two surfaces of one
colour (a wall and the floor): with one plane, the floor would become the wall (on the version-2
validation set that alone made a few pairs' EPE worse by up to 2.5 px).

``--planes auto`` then filters the whole map once more with a small colour-weighted median
(:data:`~deeppruner.inference.filtering.FINAL_MEDIAN`, run by
:class:`~deeppruner.inference.predictor.FilteredPredictor`).

Layout: ``disparity`` (H, W) float32 px of the left view; ``left_rgb`` (H, W, 3) uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PLANE_MODES", "PlaneConfig", "check_planes", "fit_plane", "flat_segments", "noise_level",
           "refine_with_planes"]

PLANE_MODES = ("auto", "off")
"""``--planes`` choices: ``auto`` (the default: the stage runs after any ``--filter`` but ``none``)
and ``off``."""


def check_planes(mode: str) -> None:
    """Refuse an unknown ``--planes`` mode with a one-line :class:`~deeppruner.DeepPrunerInputError`."""
    from ..errors import DeepPrunerInputError

    if mode not in PLANE_MODES:
        raise DeepPrunerInputError(f"--planes: unknown mode {mode!r}; choose one of {', '.join(PLANE_MODES)}")


@dataclass(frozen=True)
class PlaneConfig:
    """Settings of :func:`refine_with_planes` (chosen on the synthetic validation sets at
    256x512, ``benchmarks/NOTES_train.md``, 2026-12-25; the optimum was flat around them;
    ``noise_threshold`` on version-2 validation pairs made with 2.5 and 4 times the sensor noise).

    * ``edge_threshold``: grey levels (largest of the three channels) a link between two
      4-neighbours may change by and still join them in a flat segment.
    * ``noise_threshold``: the edge threshold is at least this many times the left image's
      noise (:func:`noise_level`), so that a noisy camera's walls do not fall apart into
      crumbs too small to fit (0 keeps ``edge_threshold`` fixed).
    * ``smoothing``: Gaussian sigma (px) of the blur before those differences (sensor noise).
    * ``min_area``: smallest segment fitted, as a fraction of the image's pixels.
    * ``inlier_threshold``: px from the plane at which a pixel counts as supporting it.
    * ``min_inliers``: fraction of a segment's (sampled) pixels that must support its first plane.
    * ``max_planes``: planes a segment may take.
    * ``min_extra_inliers``: fraction of the segment's (sampled) pixels a further plane must hold,
      among those no earlier plane holds.
    * ``view_margin``: px by which a pixel's match ``x - d`` must lie inside the right image for
      the pixel to take part in the fit (every pixel of the segment is still moved).
    * ``min_in_view``: fraction of a segment that must be in view (by ``view_margin``) for only
      those pixels to vote; in a segment with fewer, all its pixels vote.
    * ``hypotheses``: random three-pixel planes tried per segment.
    * ``samples``: pixels of a segment (at most) the hypotheses are scored on.
    * ``seed``: of the sampling, so that a map is refined the same way every time.
    """

    edge_threshold: float = 3.0
    noise_threshold: float = 1.25
    smoothing: float = 0.8
    min_area: float = 0.003
    inlier_threshold: float = 2.0
    min_inliers: float = 0.5
    max_planes: int = 2
    min_extra_inliers: float = 0.1
    view_margin: float = 4.0
    min_in_view: float = 0.2
    hypotheses: int = 150
    samples: int = 3000
    seed: int = 0

    def __post_init__(self) -> None:
        if (self.edge_threshold <= 0 or self.noise_threshold < 0 or self.smoothing < 0 or not 0 < self.min_area < 1
                or self.inlier_threshold <= 0 or not 0 < self.min_inliers <= 1 or not 0 < self.min_extra_inliers <= 1
                or not 0 <= self.min_in_view <= 1 or self.max_planes < 1 or self.hypotheses < 1 or self.samples < 3):
            raise ValueError(f"PlaneConfig: thresholds must be positive (noise_threshold may be 0), min_area, "
                             f"min_in_view and the inlier shares fractions, "
                             f"max_planes and hypotheses >= 1 and samples >= 3, got {self}")


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W, C) float32 image blurred by a separable Gaussian (radius 4 sigma, edges mirrored)."""
    if sigma == 0:
        return image
    radius = max(1, int(4 * sigma + 0.5))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2).astype(np.float32)
    taps /= taps.sum()
    out = image
    for axis in (0, 1):
        pad = [(0, 0)] * out.ndim
        pad[axis] = (radius, radius)
        padded = np.pad(out, pad, mode="symmetric")
        n = out.shape[axis]
        out = sum(t * np.take(padded, np.arange(k, k + n), axis=axis) for k, t in enumerate(taps))
    return out


_LOW_QUANTILE = 0.2
# |N(0, 1)| has this quantile at _LOW_QUANTILE: the inverse normal CDF at 0.6.
_HALF_NORMAL_AT_LOW_QUANTILE = 0.2533471


def noise_level(left_rgb: np.ndarray) -> float:
    """Estimated standard deviation (grey levels) of the pixel noise of an (H, W, 3) image's grey
    (channel mean) version, from a low quantile of the magnitude of the second difference in x
    and y.  That operator (Immerkaer 1996) cancels flat and linearly shaded surfaces and has std
    6 sigma on white noise of std sigma.  The low quantile reads the flattest fifth of the image,
    so texture inflates the estimate only when it covers most of the image (half of it textured:
    about twice the noise)."""
    grey = np.asarray(left_rgb, dtype=np.float32).mean(2)
    if min(grey.shape) < 3:
        return 0.0
    rows = grey[:-2] - 2 * grey[1:-1] + grey[2:]
    both = rows[:, :-2] - 2 * rows[:, 1:-1] + rows[:, 2:]
    return float(np.quantile(np.abs(both), _LOW_QUANTILE) / (6 * _HALF_NORMAL_AT_LOW_QUANTILE))


def _components(joined_right: np.ndarray, joined_down: np.ndarray, member: np.ndarray) -> np.ndarray:
    """Labels (H, W) int64 of the 4-connected components of ``member`` pixels along the joined
    links (``joined_right`` (H, W-1): pixel to its right neighbour; ``joined_down`` (H-1, W)),
    numbered 0.. in raster order of their first pixel; -1 off ``member``."""
    h, w = member.shape
    index = np.arange(h * w).reshape(h, w)
    a = np.concatenate([index[:, :-1][joined_right], index[:-1][joined_down]])
    b = np.concatenate([index[:, 1:][joined_right], index[1:][joined_down]])
    parent = np.arange(h * w)
    # Hooking every link's larger root under its smaller one, then halving paths until each
    # pixel points at its root, merges whole chains per round: a handful of rounds, not one
    # per pixel of the longest path.
    while True:
        ra, rb = parent[a], parent[b]
        differ = ra != rb
        if not differ.any():
            break
        np.minimum.at(parent, np.maximum(ra, rb)[differ], np.minimum(ra, rb)[differ])
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    # Parents only ever point at smaller indices of the same component, so each root is its
    # component's first pixel in raster order and np.unique's sorted roots number them so.
    labels = np.full(h * w, -1, dtype=np.int64)
    inside = member.ravel()
    labels[inside] = np.unique(parent[inside], return_inverse=True)[1]
    return labels.reshape(h, w)


def flat_segments(left_rgb: np.ndarray, config: PlaneConfig = PlaneConfig()) -> np.ndarray:
    """The flat segments of an (H, W, 3) uint8 image: (H, W) int64 labels 0..K-1, -1 for pixels
    with a link of ``config.edge_threshold`` grey levels or more (after the blur; or of
    ``config.noise_threshold`` times :func:`noise_level` where that is more) to any 4-neighbour."""
    threshold = config.edge_threshold
    if config.noise_threshold > 0:
        threshold = max(threshold, config.noise_threshold * noise_level(left_rgb))
    image = _blur(np.asarray(left_rgb, dtype=np.float32), config.smoothing)
    weak_right = np.abs(np.diff(image, axis=1)).max(2) < threshold
    weak_down = np.abs(np.diff(image, axis=0)).max(2) < threshold
    flat = np.ones(image.shape[:2], dtype=bool)
    flat[:, :-1] &= weak_right
    flat[:, 1:] &= weak_right
    flat[:-1] &= weak_down
    flat[1:] &= weak_down
    return _components(flat[:, :-1] & flat[:, 1:], flat[:-1] & flat[1:], flat)


def fit_plane(x: np.ndarray, y: np.ndarray, d: np.ndarray, config: PlaneConfig = PlaneConfig(),
              rng: np.random.Generator | None = None) -> tuple[np.ndarray, float]:
    """RANSAC plane ``d = a x + b y + c`` through points (1-D arrays, px): ``config.hypotheses``
    planes through three random points, the one with the most points within
    ``config.inlier_threshold`` refitted by least squares on those points.  Returns
    ``(array([a, b, c]), fraction of the points within the threshold of the refitted plane)``."""
    rng = rng if rng is not None else np.random.default_rng(config.seed)
    design = np.stack([x, y, np.ones_like(x)], 1).astype(np.float64)
    d = np.asarray(d, dtype=np.float64)
    picks = rng.integers(0, len(d), (config.hypotheses, 3))
    triples = design[picks]
    solvable = np.abs(np.linalg.det(triples)) > 1e-6  # three collinear points fix no plane
    if solvable.any():
        planes = np.linalg.solve(triples[solvable], d[picks][solvable][..., None])[..., 0]
        support = np.abs(design @ planes.T - d[:, None]) < config.inlier_threshold
        inliers = support[:, support.sum(0).argmax()]
    else:  # all points on one line: least squares fits that line (the minimum-norm plane through it)
        inliers = np.ones(len(d), dtype=bool)
    plane = np.linalg.lstsq(design[inliers], d[inliers], rcond=None)[0]
    return plane, float(np.mean(np.abs(design @ plane - d) < config.inlier_threshold))


def refine_with_planes(disparity: np.ndarray, left_rgb: np.ndarray,
                       config: PlaneConfig = PlaneConfig()) -> tuple[np.ndarray, np.ndarray]:
    """``disparity`` (H, W) with every flat segment of ``left_rgb`` that the map supports as a
    plane moved onto its planes (each pixel onto the one nearest its value).  Returns the refined
    (H, W) float32 map and the (H, W) bool mask of the segments' pixels (moved or not)."""
    disparity = np.asarray(disparity, dtype=np.float32)
    h, w = disparity.shape
    labels = flat_segments(left_rgb, config)
    refined, replaced = disparity.copy(), np.zeros((h, w), dtype=bool)
    members = labels.ravel()
    order = np.argsort(members, kind="stable")
    sizes = np.bincount(members[members >= 0], minlength=0)
    starts = np.concatenate([[0], np.cumsum(sizes)]) + np.count_nonzero(members < 0)
    rng = np.random.default_rng(config.seed)
    for label in np.flatnonzero(sizes >= config.min_area * h * w):
        pixels = order[starts[label]:starts[label + 1]]
        y, x = np.divmod(pixels, w)
        values = disparity.ravel()[pixels]
        # Where the match falls outside the right image the map is the network's guess from the
        # surroundings, not a match, and its errors there are shared: those pixels do not vote.
        seen = pixels[x - values >= config.view_margin]
        voters = seen if len(seen) >= config.min_in_view * len(pixels) else pixels
        sample = voters if len(voters) <= config.samples else rng.choice(voters, config.samples, replace=False)
        planes = _segment_planes(sample % w, sample // w, disparity.ravel()[sample], config, rng)
        if not planes:
            continue
        on_planes = np.stack([a * x + b * y + c for a, b, c in planes])
        nearest = np.abs(on_planes - values).argmin(0)
        refined.ravel()[pixels] = on_planes[nearest, np.arange(len(pixels))]
        replaced.ravel()[pixels] = True
    return refined, replaced


def _segment_planes(x: np.ndarray, y: np.ndarray, d: np.ndarray, config: PlaneConfig,
                    rng: np.random.Generator) -> list[np.ndarray]:
    """The planes (``[a, b, c]`` each) one segment's sampled points support: none when the first
    holds under ``config.min_inliers`` of them, else it and up to ``config.max_planes - 1`` more,
    each fitted to the points no plane holds yet and kept while it holds ``min_extra_inliers``."""
    plane, support = fit_plane(x, y, d, config, rng)
    if support < config.min_inliers:
        return []
    planes = [plane]
    free = np.abs(plane[0] * x + plane[1] * y + plane[2] - d) >= config.inlier_threshold
    need = max(config.min_extra_inliers * len(d), 3)
    while len(planes) < config.max_planes and free.sum() >= need:
        plane, _ = fit_plane(x[free], y[free], d[free], config, rng)
        held = free & (np.abs(plane[0] * x + plane[1] * y + plane[2] - d) < config.inlier_threshold)
        if held.sum() < need:
            break
        planes.append(plane)
        free &= ~held
    return planes
