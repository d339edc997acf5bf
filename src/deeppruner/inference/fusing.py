"""Running the learned fusion (:mod:`deeppruner.network.fusion`) on numpy maps.

``--filter fusion`` median-filters the default pair's per-pixel pick as ``--filter median`` does,
then lets :class:`~deeppruner.network.fusion.FusionNet` choose per pixel among that filtered map
and each network's own map.  Its weights were trained on the embedded Best and Fast files' maps
only, so :func:`check_fusion_parts` refuses any other model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
import torch

from ..classical.sgm import SGMConfig, semi_global_matching

__all__ = ["FUSION_PARTS", "FUSION_TRAINED_ON", "SGM_CANDIDATE", "SGM_MAX_WIDTH", "candidate_spread",
           "check_fusion_parts", "fuse_maps", "fused_uncertainty", "fusion_applies", "sgm_candidate",
           "with_sgm_candidate"]

FUSION_PARTS = ("best-kitti", "fast-kitti")
"""The ``--model`` parts the embedded fusion was trained for (their embedded weights), in order."""

FUSION_TRAINED_ON: Mapping[str, str] = MappingProxyType({
    "best-kitti": "cef02d504ada58fe13f530bcc2e9ef818a6ac7fe81c5da866d4cb91c3313ce57",
    "fast-kitti": "ab57bc8920b008b9bb0ab4a4eafdbe1c82057611412adb173438b73e91cc8a79",
})
"""sha256 of the embedded weights files whose maps trained the embedded fusion: a new Best or Fast
file needs a new fusion (``recipes/default_model.sh`` step 11; ``tests/inference/test_fusing.py``
checks that the installed files are these)."""


SGM_CANDIDATE = SGMConfig(max_disparity=192, census_tolerance=2.0)
"""The semi-global matching a four-candidate fusion takes as its last candidate (the networks'
disparity range; a ternary census that ignores grey-level differences up to 2, which sensor noise
flips in a binary census: with the patch-correlation fusion it validated better than the binary
census that fusion was trained on, ``benchmarks/NOTES_train.md``, 2026-12-24; the fusion embedded
on 2026-12-25 was trained on its maps)."""

SGM_MAX_WIDTH = 32.0
"""Cap (px) of the SGM candidate's uncertainty, its left-right difference (unbounded where the
check leaves the image)."""


def sgm_candidate(left_rgb: np.ndarray, right_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The SGM map of an HxWx3 uint8 pair and its uncertainty (the left-right difference, capped
    at :data:`SGM_MAX_WIDTH`), both HxW float32 px: a fusion's candidate beside the networks'."""
    disparity, difference = semi_global_matching(left_rgb, right_rgb, SGM_CANDIDATE)
    return disparity, np.minimum(difference, SGM_MAX_WIDTH)


def with_sgm_candidate(count: int, disparities: np.ndarray, uncertainties: np.ndarray, left_rgb: np.ndarray,
                       right_rgb: np.ndarray, sgm: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The (``count``, H, W) candidates and uncertainties a fusion of ``count`` candidates takes:
    the (M, H, W) ``disparities`` and ``uncertainties`` (the filtered map, then each network's),
    followed by :func:`sgm_candidate` of the pair (or ``sgm``, its maps made before) when
    ``count`` is M + 1."""
    m = len(disparities)
    if count == m:
        return disparities, uncertainties
    if count != m + 1:
        raise ValueError(f"with_sgm_candidate: a fusion of {count} candidates cannot take {m} maps")
    d, u = sgm if sgm is not None else sgm_candidate(left_rgb, right_rgb)
    return np.concatenate([disparities, d[None]]), np.concatenate([uncertainties, u[None]])


def fusion_applies(parts: Sequence[str | None], random_weights: bool = False, backend: str | None = None) -> bool:
    """Whether the embedded fusion was trained for this model: the embedded ``best-kitti`` and
    ``fast-kitti`` weights, in that order, on the torch backend."""
    return tuple(parts) == FUSION_PARTS and not random_weights and backend in (None, "torch")


def check_fusion_parts(parts: Sequence[str | None], random_weights: bool = False, backend: str | None = None) -> None:
    """Refuse ``--filter fusion`` for anything but the embedded ``best-kitti+fast-kitti`` (one line)."""
    from ..errors import DeepPrunerInputError

    if not fusion_applies(parts, random_weights, backend):
        model = "+".join(str(p) for p in parts)
        raise DeepPrunerInputError(
            f"--filter fusion: its weights were trained on the maps of the embedded {'+'.join(FUSION_PARTS)} "
            f"(torch backend) only, not --model {model}{' --random-weights' if random_weights else ''}; "
            "use --filter median")


def fuse_maps(model: Any, left_rgb: np.ndarray, right_rgb: np.ndarray, disparities: np.ndarray,
              uncertainties: np.ndarray, device: str = "cpu", bf16: bool = False) -> np.ndarray:
    """``model``'s fused HxW float32 disparity from (M, H, W) candidate maps (the filtered map
    first, then each network's) and their uncertainties, for the HxWx3 uint8 pair.

    With ``bf16`` (what ``--precision bf16`` asks of the networks) the fusion's convolutions run
    under bfloat16 autocast, about 1.9x faster on a CPU with AVX512-BF16 (measured at 384x1248); the warps, patch
    correlations and the blend stay in float32 (autocast's policy and :class:`FusionNet`'s cast).
    """
    def image(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.array(a)).permute(2, 0, 1)[None].to(device)  # a copy: Pillow arrays are read-only

    def maps(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None].to(device)

    with torch.inference_mode(), torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=bf16):
        out = model(image(left_rgb), image(right_rgb), maps(disparities), maps(uncertainties))
    return out[0, 0].float().cpu().numpy()


def fused_uncertainty(fused: np.ndarray, candidates: np.ndarray, uncertainty: np.ndarray) -> np.ndarray:
    """The uncertainty (px) ``--filter fusion`` returns with the ``fused`` HxW map: the pick's
    confidence-range width ``uncertainty`` combined, as independent errors (root of the sum of
    squares), with the spread (max - min) of the fused map and the (M, H, W) ``candidates`` it
    came from at each pixel (all of them, the SGM map included).

    Where the networks, the filter, SGM and the fusion agree it stays the range width; where they
    disagree the pixel is less certain than any one network's range says.  On the validation sets
    (``benchmarks/NOTES_train.md``, 2026-12-23) it lowered the three-candidate fusion's AUSE
    against the range width alone by about a quarter (EPE) to a third (D1); with the SGM map
    among the candidates (2026-12-24) the four-candidate fusion's AUSE is lower again than with
    the networks' spread alone (v1: EPE -18 %, D1 -30 %; v2: -2 % and -4 %).
    """
    spread = candidate_spread(fused, candidates)
    return np.hypot(np.asarray(uncertainty, dtype=np.float32), spread).astype(np.float32)


def candidate_spread(fused: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Per pixel, max - min (px) over the ``fused`` HxW map and its (M, H, W) ``candidates``:
    how far the fusion and the maps it chose among disagree (float32 HxW)."""
    stack = np.concatenate([np.asarray(fused, dtype=np.float32)[None], np.asarray(candidates, dtype=np.float32)])
    return stack.max(0) - stack.min(0)
