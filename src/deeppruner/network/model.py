"""The DeepPruner network: features -> PatchMatch -> confidence range -> pruned aggregation -> refinement.

Layout conventions: images and features are (B, C, H, W); disparities inside the network are in
pixels of the level they live on (1/4 for Best, 1/8 for Fast at the cost volume); all maps in
:class:`DeepPrunerOutput` are (B, H, W) at input resolution, in input pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from .aggregation import CostAggregator
from .config import DEFAULT_PRESET, DeepPrunerConfig
from .costvolume import cost_volume
from .execution import Executable
from .features import FeatureExtractor
from .patchmatch import make_patch_match_noise, patch_match_1d
from .prediction import PaddedPredictor
from .warping import CorrelationVolume
from .pruning import ConfidenceRangePredictor, stretch_range, uniform_samples, with_range_ends
from .refinement import Refinement, upsample_disparity



@dataclass
class DeepPrunerOutput:
    """Full-resolution (B, H, W) maps of one forward pass.

    ``disparity`` is the final map (the last refinement stage).  ``refined_disparity`` is the
    first refinement stage's map (equal to ``disparity`` for Best), ``ca_disparity`` the cost
    aggregation's (without refinement, ``use_refinement=False``, all three are one tensor, so
    a loss counts it once: see :func:`deeppruner.network.losses.refined_maps`) and
    ``min_disparity`` / ``max_disparity`` the confidence range bounds as predicted (before
    ordering and stretching).  ``intermediates`` holds level-resolution tensors when requested
    (see :meth:`DeepPruner.forward`).
    """

    disparity: torch.Tensor
    refined_disparity: torch.Tensor
    ca_disparity: torch.Tensor
    min_disparity: torch.Tensor
    max_disparity: torch.Tensor
    intermediates: dict[str, Any] = field(default_factory=dict)

    @property
    def uncertainty(self) -> torch.Tensor:
        """Width of the predicted confidence range, |upper - lower| (B, H, W)."""
        return (self.max_disparity - self.min_disparity).abs()


class DeepPruner(Executable, PaddedPredictor, nn.Module):
    """DeepPruner (Duggal et al., ICCV 2019) for one :class:`DeepPrunerConfig`.

    How it runs (kernels, threads, factored volumes) is ``self.execution``, an
    :class:`~deeppruner.network.execution.ExecutionOptions` replaced by :meth:`with_execution`;
    profilers attach with :meth:`register_stage_hook` (see :mod:`deeppruner.network.execution`).
    """

    def __init__(self, config: DeepPrunerConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or DeepPrunerConfig.preset("best-kitti")
        pm = config.patch_match
        c = config.feature_planes
        crp_samples = pm.sample_count + 2
        self.feature_extraction = FeatureExtractor(config)
        if config.use_crp:
            self.range_predictor = ConfidenceRangePredictor(2 * c + 1, config.hourglass_planes, crp_samples)
            ca_samples = config.post_crp_sample_count + 2
            ca_planes = 2 * c + 1 + 2 * crp_samples
        else:
            ca_samples, ca_planes = crp_samples, 2 * c + 1
        self.aggregation = CostAggregator(ca_planes, config.hourglass_planes)
        self.refinement = Refinement(config.refinement_planes, ca_samples) if config.use_refinement else None
        self.weights_source = "random initialisation"
        self._init_execution()

    # ------------------------------------------------------------------ stages
    def factored_volume_convs(self) -> list[tuple[nn.Module, str, int, int]]:
        """(owner, attribute, left planes, sample-dependent planes) of each cost-volume network's first conv."""
        c = self.config.feature_planes
        stems = [self.aggregation.stem] + ([self.range_predictor.stem] if self.config.use_crp else [])
        return [(stem[0][0], "0", c, c + 1) for stem in stems]

    def _cost_volume(self, left: torch.Tensor, right: torch.Tensor, samples: torch.Tensor,
                     *extras: torch.Tensor) -> Any:
        return cost_volume(left, right, samples, *extras, factored=self.execution.factored_volumes,
                           reference=self.execution.reference_kernels)

    def _patch_match(self, left: torch.Tensor, right: torch.Tensor, low: torch.Tensor, high: torch.Tensor,
                     count: int, noise: torch.Tensor | None, scorer: Any) -> torch.Tensor:
        pm = self.config.patch_match
        return patch_match_1d(left, right, low, high, count, pm.iteration_count, pm.propagation_filter_size,
                              pm.temperature, pm.propagation_axes, noise,
                              reference=self.execution.reference_kernels, scorer=scorer)

    def forward(self, left: torch.Tensor, right: torch.Tensor,
                patch_match_noise: Sequence[torch.Tensor] | None = None,
                return_intermediates: bool = False) -> DeepPrunerOutput:
        """Run the network on ImageNet-normalised (B, 3, H, W) images.

        H and W must be multiples of ``config.size_multiple`` and at least ``config.min_size``
        (:meth:`predict` pads any size).  ``patch_match_noise`` replaces the random particle
        offsets: one (B, K, H/s, W/s) tensor in [0, 1) per PatchMatch call, in call order.
        With ``return_intermediates`` the output's ``intermediates`` holds the level-resolution
        tensors that the reference fixtures record.
        """
        cfg = self.config
        self._check_input(left, right)
        noise = list(patch_match_noise) if patch_match_noise is not None else []
        expected_calls = 1 + int(cfg.use_crp and cfg.post_crp_sampler == "patch_match")
        if noise and len(noise) != expected_calls:
            raise ValueError(f"patch_match_noise needs {expected_calls} tensor(s), got {len(noise)}")
        noise_iter = iter(noise)
        inter: dict[str, Any] = {}

        # Shared weights for both views.  At inference one batched pass is cheaper; in training
        # separate passes keep per-view batch-norm statistics, as the released models used.
        b = left.shape[0]
        reference = self.execution.reference_kernels
        with self._stage("feature_extraction"):
            if self.training:
                features = tuple(torch.cat(pair, dim=0) for pair in
                                 zip(self.feature_extraction(left), self.feature_extraction(right)))
            else:
                features = self.feature_extraction(torch.cat((left, right), dim=0))
        matching_left, matching_right = features[0][:b], features[0][b:]
        if return_intermediates:
            inter["features_left"] = [f[:b] for f in features]
            inter["features_right"] = [f[b:] for f in features]
        # Refinement needs the left guidance only: at inference, copies let the right halves go.
        guidance = [f[:b] if self.training or return_intermediates else f[:b].clone() for f in features[1:]]
        del features

        # PatchMatch-1 over the full range.  Every later search lies inside it, so one
        # correlation volume over the full range serves all PatchMatch evaluations.
        with self._stage("patch_match_1"), self._patch_match_threads():
            full_low = torch.zeros_like(matching_left[:, :1])
            full_high = full_low + cfg.level_max_disp
            scorer = None if reference else CorrelationVolume(
                matching_left, matching_right, cfg.level_max_disp,
                method="matmul" if self.execution.matmul_correlation else "exact")
            pm_count = cfg.patch_match.sample_count
            particles = self._patch_match(matching_left, matching_right, full_low, full_high, pm_count,
                                          next(noise_iter, None), scorer)
            pm_outputs = [particles]
            samples = with_range_ends(particles, full_low, full_high)

        # Confidence range prediction, then the post-CRP samples inside the pruned range.
        if cfg.use_crp:
            with self._stage("confidence_range"):
                volume = self._cost_volume(matching_left, matching_right, samples)
                (low, low_feats, raw_low, raw_low_feats), (high, high_feats, raw_high, raw_high_feats) = \
                    self.range_predictor(volume, samples.to(volume.dtype))
                del volume
            if return_intermediates:
                inter["min_disparity_predictor_output"] = (raw_low, raw_low_feats)
                inter["max_disparity_predictor_output"] = (raw_high, raw_high_feats)
            with self._stage("patch_match_2"), self._patch_match_threads():
                count = cfg.post_crp_sample_count
                s_low, s_high = stretch_range(low, high, count, cfg.level_max_disp)
                if cfg.post_crp_sampler == "patch_match":
                    post = self._patch_match(matching_left, matching_right, s_low, s_high, count,
                                             next(noise_iter, None), scorer)
                    pm_outputs.append(post)
                else:
                    post = uniform_samples(s_low, s_high, count)
                samples = with_range_ends(post, s_low, s_high)
            extras: tuple[torch.Tensor, ...] = (low_feats, high_feats)
        else:
            low, high = full_low, full_high
            extras = ()
        del scorer
        if return_intermediates:
            inter["patch_match_outputs"] = pm_outputs

        with self._stage("cost_aggregation"):
            volume = self._cost_volume(matching_left, matching_right, samples, *extras)
            ca_disparity, ca_logits = self.aggregation(volume, samples)
            del volume
        if return_intermediates:
            inter["cost_aggregator_output"] = (ca_disparity, ca_logits)

        scale = cfg.scale
        with self._stage("refinement"):
            if self.refinement is not None:
                coarse, stages = self.refinement(ca_disparity, ca_logits, guidance)
                if return_intermediates:
                    inter["refinement_net_output"] = stages[0]
                ca_full = upsample_disparity(coarse, scale // 2)
                refined_full = [self._to_full_resolution(s, left.shape[-1]) for s in stages]
            else:
                ca_full = upsample_disparity(ca_disparity, scale)
                refined_full = [ca_full]

        final = refined_full[-1].squeeze(1)
        return DeepPrunerOutput(
            disparity=final,
            refined_disparity=final if len(refined_full) == 1 else refined_full[0].squeeze(1),
            ca_disparity=final if self.refinement is None else ca_full.squeeze(1),
            min_disparity=upsample_disparity(low, scale).squeeze(1),
            max_disparity=upsample_disparity(high, scale).squeeze(1),
            intermediates=inter,
        )

    @staticmethod
    def _to_full_resolution(disparity: torch.Tensor, width: int) -> torch.Tensor:
        # Repeated x2 steps, not one large step: the released models were trained that way.
        while disparity.shape[-1] < width:
            disparity = upsample_disparity(disparity, 2)
        return disparity

    def _network_name(self) -> str:
        return f"DeepPruner-{self.config.variant}"

    # ------------------------------------------------------------------ numpy API
    def predict(self, left_rgb: np.ndarray, right_rgb: np.ndarray,
                patch_match_noise: Sequence[torch.Tensor] | None = None,
                seed: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
        """Disparity and uncertainty (float32 HxW, input pixels) for uint8 HxWx3 images of any size.

        The normalised images are zero-padded at the top and on the right up to
        :meth:`padded_size` (so pixel rows and columns keep their x coordinates) and the
        outputs are cropped back.  Runs under ``torch.inference_mode`` in eval mode.

        Reproducible: without ``patch_match_noise`` the PatchMatch particles come from
        :func:`~deeppruner.network.patchmatch.make_patch_match_noise` with ``seed`` (0 by
        default, like ``deeppruner predict --seed``), so two calls on one pair give the same map
        and equal the command line's for the same seed.  ``seed=None`` draws them from torch's
        global generator instead.
        """
        def run(left: torch.Tensor, right: torch.Tensor) -> DeepPrunerOutput:
            noise = patch_match_noise
            if noise is None and seed is not None:  # sized for the padded input
                noise = [n.to(left.device) for n in make_patch_match_noise(self.config, *left.shape[-2:], seed)]
            return self(left, right, patch_match_noise=noise)

        return self._predict_padded(left_rgb, right_rgb, run)


DEFAULT_WEIGHTS: dict[str, str] = {"best-kitti": "best_kitti_synthetic.pt", "fast-kitti": "fast_kitti_synthetic.pt"}
"""Preset -> file name in ``deeppruner/assets`` of the trained weights shipped for it."""

RANDOM_WEIGHTS = "random"
"""``load_model(preset, weights=RANDOM_WEIGHTS)``: untrained weights, asked for explicitly."""

RANDOM_INIT_SEED = 0
"""Seed of the random initialisation, so that even untrained runs are reproducible."""


def default_weights_path(preset: str) -> Path | None:
    """Path of the embedded trained weights for ``preset``, or None if none ship with the package."""
    from importlib import resources

    name = DEFAULT_WEIGHTS.get(preset)
    if name is None:
        return None
    path = Path(str(resources.files("deeppruner") / "assets" / name))
    return path if path.is_file() else None


def weights_sha256(spec: str | Path) -> str:
    """The sha256 (hex) of the weights file behind ``spec``: a preset's embedded file, else the path.

    What records which weights made a result (the fusion's training maps, validation caches), so
    the same bytes under two names count as one file.  Raises
    :class:`~deeppruner.DeepPrunerInputError` naming the file when it cannot be read.
    """
    import hashlib

    from ..errors import DeepPrunerInputError

    path = default_weights_path(str(spec)) or Path(spec)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as error:
        raise DeepPrunerInputError(f"{path}: cannot read the weights ({error.strerror})") from None


def shipped_presets() -> list[str]:
    """Presets whose trained weights are installed with the package."""
    return [p for p in DEFAULT_WEIGHTS if default_weights_path(p) is not None]


def no_weights_message(preset: str) -> str:
    """The one-line refusal for a preset without shipped weights (names what to pass)."""
    shipped = shipped_presets()
    return (f"{preset}: no trained weights ship for this preset (shipped: "
            f"{', '.join(shipped) if shipped else 'none'}); pass a checkpoint file "
            f"(--model FILE --preset {preset}, or load_model({preset!r}, 'FILE')), or ask for "
            f"untrained weights with --random-weights (load_model({preset!r}, weights='random'))")


def load_model(preset: str | None = DEFAULT_PRESET, weights: str | os.PathLike[str] | None = None,
               device: str | torch.device = "cpu") -> DeepPruner:
    """Create a model in eval mode, with weights from a file or the embedded default.

    * ``weights=None``: the trained weights shipped for ``preset`` (:data:`DEFAULT_WEIGHTS`);
      a preset without them is refused (:class:`DeepPrunerInputError`, a ``ValueError``).
    * ``weights="random"``: untrained weights, seeded (:data:`RANDOM_INIT_SEED`), so even
      they are reproducible; ``model.weights_source`` says ``random initialisation``.
    * a file: an official checkpoint (``{'state_dict': ...}``, ``module.`` prefixes; its
      network is ``preset``'s, which is required) or one of ours, whose saved ``config`` is
      restored in full (``max_disp``, PatchMatch settings, ...); a ``preset`` given with
      one of ours must agree with its variant and sampler.

    ``preset="psmnet"`` gives a :class:`~deeppruner.network.psmnet.PSMNet` (official PSMNet
    weights from a file, or ``weights="random"``).

    A wrong-variant or corrupt file raises a ``ValueError`` naming the file.
    """
    from ..errors import DeepPrunerInputError
    from .weights import checkpoint_config, load_weights, read_checkpoint

    if preset == "psmnet":  # PSMNet (CVPR 2018), e.g. with the authors' released weights
        from .psmnet_weights import load_psmnet

        if weights is None:
            raise DeepPrunerInputError(no_weights_message(preset))
        random = str(weights) == RANDOM_WEIGHTS
        return load_psmnet(None if random else weights, device)  # type: ignore[return-value]
    if preset is not None:
        config = DeepPrunerConfig.preset(preset)
    if weights is not None and str(weights) == RANDOM_WEIGHTS:
        if preset is None:
            raise DeepPrunerInputError("random weights: name the preset to build")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_INIT_SEED)
            model = DeepPruner(config)
        return model.to(device).eval()
    if weights is None:
        if preset is None:
            raise DeepPrunerInputError("load_model: needs a preset or a weights file")
        weights = default_weights_path(preset)
        if weights is None:
            raise DeepPrunerInputError(no_weights_message(preset))
    data = read_checkpoint(weights)
    saved = checkpoint_config(data, weights)
    if saved is not None:
        if preset is not None and (saved.variant, saved.post_crp_sampler) != \
                (config.variant, config.post_crp_sampler):
            raise DeepPrunerInputError(
                f"{weights}: this is a DeepPruner-{saved.variant} checkpoint ({saved.post_crp_sampler} "
                f"sampler), not preset {preset}; leave --preset out (the file says)")
        config = saved
    elif preset is None:
        raise DeepPrunerInputError(
            f"{weights}: an official checkpoint does not store its network; name its preset "
            "(--preset)")
    model = DeepPruner(config)
    load_weights(model, weights, data=data)
    return model.to(device).eval()
