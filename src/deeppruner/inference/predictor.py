"""Predictors: what runs a model on one pair of uint8 images.

**Determinism**: PatchMatch draws random particles; :func:`TorchPredictor.predict` draws them
through :meth:`deeppruner.DeepPruner.predict`'s ``seed`` (0 by default), i.e.
:func:`deeppruner.network.patchmatch.make_patch_match_noise`, so the same pair always gives
the same disparity, the library equals the command line, and the PyTorch and ONNX backends
(:class:`deeppruner.inference.export.OnnxPredictor`) see identical noise.

**Filtering**: :class:`FilteredPredictor` wraps either backend with the weighted median of
:mod:`deeppruner.inference.filtering` (deterministic too), which the command line applies by
default (``--filter median``).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Predictor:
    """What :func:`predict_pairs` needs: ``config`` and ``predict(left, right, noise_seed)``."""

    config: Any
    weights_source: str = "unknown"
    name: str = "predictor"
    filter_name: str = "none"
    """The ``--filter`` applied after the network (``none`` for a bare one; :class:`FilteredPredictor` says which)."""
    filter_weight: float = 1.0
    """Prior weight of this predictor's map among the maps of a joint filter (relative to the
    others'; see :meth:`candidate_weights`)."""

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(disparity, uncertainty) float32 HxW for HxWx3 uint8 images."""
        raise NotImplementedError

    def predict_candidates(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Every map this predictor makes of the left view, (M, H, W) disparities and uncertainties.

        One map (M = 1, :meth:`predict`'s) here; a combined predictor returns each part's, so that
        :class:`FilteredPredictor` can filter them jointly.
        """
        disparity, uncertainty = self.predict(left_rgb, right_rgb, seed=seed)
        return disparity[None], uncertainty[None]

    def candidate_weights(self) -> tuple[float, ...]:
        """One prior weight per map of :meth:`predict_candidates`, for the joint filter's
        ``map_weights`` (here this predictor's :attr:`filter_weight`)."""
        return (self.filter_weight,)

    def pick_candidate(self, disparities: np.ndarray,
                       uncertainties: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (disparity, uncertainty) HxW that :meth:`predict` makes of
        :meth:`predict_candidates`' (M, H, W) maps: the one map here."""
        return disparities[0], uncertainties[0]

    def max_image_size(self) -> tuple[int, int] | None:
        """Largest (height, width) accepted, or None for any size."""
        return None

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """Raise a one-line error if an image of this size cannot be predicted (any size here)."""

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """The image size the network runs at for an input of ``height`` x ``width`` (the same
        here; smaller with ``--scale``), what the memory check must count."""
        return height, width


class TorchPredictor(Predictor):
    """A :class:`deeppruner.DeepPruner` with seeded PatchMatch noise (``filter_weight``: see
    :attr:`Predictor.filter_weight`)."""

    name = "torch"

    def __init__(self, model: Any, filter_weight: float = 1.0) -> None:
        self.model = model
        self.filter_weight = filter_weight
        self.config = model.config
        self.weights_source = getattr(model, "weights_source", "unknown")
        self.precision: str = getattr(model, "precision", "exact")  # set by apply_precision

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty via ``model.predict(..., seed=seed)`` (same noise as the library)."""
        # torch.from_numpy warns on read-only arrays (Pillow gives those); copying is cheap.
        left_rgb, right_rgb = (np.array(a, copy=not a.flags.writeable) for a in (left_rgb, right_rgb))
        return self.model.predict(left_rgb, right_rgb, seed=seed)


FILTERS = ("auto", "median", "joint", "fusion", "none")
"""``--filter`` choices: ``auto`` (``fusion`` for the embedded ``best-kitti+fast-kitti``, ``median``
for any other model: :func:`deeppruner.inference.loading.resolve_filter`), ``median`` (:func:`deeppruner.inference.filtering.weighted_median_filter`
on the predictor's map), ``joint`` (the same filter over every map of a combined model at once;
``median`` for one network), ``fusion`` (``median``, then the learned fusion of
:mod:`deeppruner.inference.fusing`; the embedded Best + Fast pair only) or ``none``."""

DEFAULT_FILTER = "auto"
"""What ``predict``, ``evaluate``, ``demo`` and ``serve`` apply by default (and :func:`load_predictor`)."""


class WrappingPredictor(Predictor):
    """A predictor around another, :attr:`inner`: every method passes through to it, and every
    attribute this class does not define (``precision``, ``model``, ``fusion``, ``base``,
    ``filter_candidates``, ...) is read from it, so code written for the wrapped predictor keeps
    working.  Subclasses override what they change (``--vertical-align``, ``--scale``)."""

    def __init__(self, inner: Predictor) -> None:
        self.inner = inner
        self.config = inner.config
        self.weights_source = inner.weights_source
        self.name = inner.name
        self.filter_name = inner.filter_name
        self.filter_weight = inner.filter_weight

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The inner prediction."""
        return self.inner.predict(left_rgb, right_rgb, seed=seed)

    def predict_candidates(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The inner candidate maps."""
        return self.inner.predict_candidates(left_rgb, right_rgb, seed=seed)

    def candidate_weights(self) -> tuple[float, ...]:
        """The inner prior weights."""
        return self.inner.candidate_weights()

    def pick_candidate(self, disparities: np.ndarray,
                       uncertainties: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inner pick."""
        return self.inner.pick_candidate(disparities, uncertainties)

    def max_image_size(self) -> tuple[int, int] | None:
        """The inner limit."""
        return self.inner.max_image_size()

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """The inner check."""
        self.inner.check_image_size(name, height, width)

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """The inner network size."""
        return self.inner.network_size(height, width)


def check_filter(name: str) -> None:
    """Refuse an unknown ``--filter`` with a one-line :class:`~deeppruner.DeepPrunerInputError`."""
    from ..errors import DeepPrunerInputError

    if name not in FILTERS:
        raise DeepPrunerInputError(f"--filter: unknown filter {name!r}; choose one of {', '.join(FILTERS)}")


def with_filter(predictor: Predictor, name: str, device: str = "cpu", planes: str = "auto") -> Predictor:
    """``predictor`` as ``--filter name --planes planes`` asks: in a :class:`FilteredPredictor`
    (on ``device``) for ``median``, ``joint`` and ``fusion`` (with the embedded fusion weights; the
    caller checks that ``predictor`` is the pair they were trained for), followed by the plane
    stage unless ``planes`` is ``off`` (:func:`~deeppruner.inference.planes.check_planes` refuses others);
    unchanged for ``none`` (:func:`check_filter` refuses anything else)."""
    from .planes import PlaneConfig, check_planes

    check_filter(name)
    check_planes(planes)
    if name == "auto":
        raise ValueError("with_filter: resolve 'auto' first (deeppruner.inference.loading.resolve_filter)")
    if name == "none":
        return predictor
    fusion = None
    if name == "fusion":
        from ..network.fusion import load_fusion

        fusion = load_fusion(device=device)
    return FilteredPredictor(predictor, device=device, joint=name == "joint", fusion=fusion,
                             planes=PlaneConfig() if planes == "auto" else None)


class FilteredPredictor(Predictor):
    """Any predictor followed by the left-image-guided weighted median filter on its disparity.

    With ``joint``, the filter takes all of the wrapped predictor's maps at once
    (:meth:`Predictor.predict_candidates`: every part's of a combined model; one network has one),
    each map's candidates weighted by :meth:`Predictor.candidate_weights`, else the map
    :meth:`Predictor.predict` returns (:meth:`Predictor.pick_candidate` of those maps: a combined
    model's per-pixel pick).  With ``fusion`` (a :class:`~deeppruner.network.fusion.FusionNet`,
    ``--filter fusion``), that filtered map and every part's own are then fused
    (:func:`~deeppruner.inference.fusing.fuse_maps`).  The uncertainty is
    the networks' unfiltered one (for ``joint`` the smallest of the maps', which is the pick's);
    with ``fusion`` it is combined with how far the candidates and the fused map disagree
    (:func:`~deeppruner.inference.fusing.fused_uncertainty`).  Under ``bf16`` precision the fusion's
    convolutions run in bfloat16 too.
    With ``planes`` (a :class:`~deeppruner.inference.planes.PlaneConfig`, ``--planes auto``) the
    filtered or fused map's weakly textured segments that it supports as planes then become those
    planes (:func:`~deeppruner.inference.planes.refine_with_planes`), the map is filtered once more
    by the small :data:`~deeppruner.inference.filtering.FINAL_MEDIAN`, and the uncertainty grows by
    how far a pixel moved in these two steps (combined as independent errors).
    The filter runs on ``device`` (the model's).
    ``config``, ``precision``, ``weights_source``, ``name``, the size limits and ``model`` are the
    wrapped predictor's.
    """

    def __init__(self, base: Predictor, config: Any = None, device: str = "cpu", joint: bool = False,
                 fusion: Any = None, planes: Any = None) -> None:
        from .filtering import MedianFilterConfig

        self.base = base
        self.device = device
        self.joint = joint
        self.fusion = fusion
        self.planes = planes
        self.filter_config = config if config is not None else MedianFilterConfig()
        self.config = base.config
        self.weights_source = base.weights_source
        self.name = base.name

    @property
    def precision(self) -> str:
        """The wrapped predictor's precision (``exact`` where it has none, e.g. ONNX)."""
        return str(getattr(self.base, "precision", "exact"))

    @property
    def filter_name(self) -> str:
        """The ``--filter`` this applies: ``joint``, ``fusion`` or ``median``, with ``+planes``
        where the plane stage follows (``--planes auto``)."""
        name = "joint" if self.joint else "fusion" if self.fusion is not None else "median"
        return name + ("+planes" if self.planes is not None else "")

    @property
    def model(self) -> Any:
        """The wrapped predictor's network (a :class:`TorchPredictor`'s ``model``)."""
        return getattr(self.base, "model")

    def max_image_size(self) -> tuple[int, int] | None:
        """The wrapped predictor's limit."""
        return self.base.max_image_size()

    def check_image_size(self, name: Any, height: int, width: int) -> None:
        """The wrapped predictor's check."""
        self.base.check_image_size(name, height, width)

    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped prediction (all its maps with ``joint``) median-filtered, guided by the left image."""
        return self.filter_candidates(left_rgb, *self.base.predict_candidates(left_rgb, right_rgb, seed=seed),
                                      right_rgb=right_rgb)

    def filter_candidates(self, left_rgb: np.ndarray, disparities: np.ndarray,
                          uncertainties: np.ndarray, right_rgb: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
        """What :meth:`predict` returns, from the wrapped predictor's
        :meth:`~Predictor.predict_candidates` maps (M, H, W) of ``left_rgb``: lets one network run
        be filtered several ways (``benchmarks/demo_pair_scores.py``).  ``right_rgb`` is needed
        with a fusion (``--filter fusion``) and unused otherwise."""
        disparity, uncertainty = self._filtered(left_rgb, disparities, uncertainties, right_rgb)
        if self.planes is None:
            return disparity, uncertainty
        from .filtering import FINAL_MEDIAN, filter_disparity
        from .planes import refine_with_planes

        planar, _ = refine_with_planes(disparity, left_rgb, self.planes)
        refined = filter_disparity(planar, left_rgb, None, FINAL_MEDIAN, self.device)
        return refined, np.hypot(uncertainty, np.abs(refined - disparity)).astype(np.float32)

    def _filtered(self, left_rgb: np.ndarray, disparities: np.ndarray, uncertainties: np.ndarray,
                  right_rgb: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The median-filtered (or fused) map and its uncertainty, before the plane stage."""
        from .filtering import filter_disparity
        from .fusing import fuse_maps, fused_uncertainty, with_sgm_candidate

        if not self.joint:
            disparity, uncertainty = self.base.pick_candidate(disparities, uncertainties)
            filtered = filter_disparity(disparity, left_rgb, uncertainty, self.filter_config, self.device)
            if self.fusion is not None:
                if right_rgb is None:
                    raise ValueError("FilteredPredictor.filter_candidates: the fusion needs right_rgb")
                candidates = np.concatenate([filtered[None], disparities])
                widths = np.concatenate([uncertainty[None], uncertainties])
                candidates, widths = with_sgm_candidate(self.fusion.config.candidates, candidates, widths,
                                                        left_rgb, right_rgb)
                fused = fuse_maps(self.fusion, left_rgb, right_rgb, candidates, widths, device=self.device,
                                  bf16=self.precision == "bf16")
                return fused, fused_uncertainty(fused, candidates, uncertainty)
            return filtered, uncertainty
        filtered = filter_disparity(disparities, left_rgb, uncertainties, self.filter_config, self.device,
                                    map_weights=self.base.candidate_weights())
        return filtered, np.asarray(uncertainties, dtype=np.float32).min(0)
