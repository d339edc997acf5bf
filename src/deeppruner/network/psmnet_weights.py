"""Official PSMNet weights: the authors' parameter names mapped onto :mod:`deeppruner.network.psmnet`.

:func:`load_psmnet` builds an eval-mode :class:`~deeppruner.network.psmnet.PSMNet` with the
released weights (``psmnet_kitti2015.tar``, MIT licence) or a state dict of ours; loading is
strict and every error is a one-line :class:`~deeppruner.errors.DeepPrunerInputError` naming
the file.
"""

from __future__ import annotations

import os
import re
from typing import Mapping

import torch

from ..errors import DeepPrunerInputError
from .psmnet import PSMNet, PSMNetConfig
from .weights import check_state_fits, read_checkpoint

__all__ = ["OFFICIAL_NAME_MAP", "from_official_psmnet_names", "load_psmnet", "load_psmnet_weights"]

# Official PSMNet parameter names (``module.`` stripped) -> this module layout, as
# (regular expression, replacement) pairs; the first matching rule applies, and every official
# name matches exactly one.  The feature-extractor rules only skip the ReLU modules that PSMNet
# counts inside its Sequentials (ours live inside ``conv_bn`` blocks); pairing the 301 feature
# tensors by position gives the same result.
OFFICIAL_NAME_MAP: tuple[tuple[str, str], ...] = (
    # feature extractor: firstconv.{0,2,4} -> firstconv.{0,1,2}; conv1.0 -> conv1; lastconv.2 -> .1
    (r"^feature_extraction\.firstconv\.0\.", "feature_extraction.firstconv.0."),
    (r"^feature_extraction\.firstconv\.2\.", "feature_extraction.firstconv.1."),
    (r"^feature_extraction\.firstconv\.4\.", "feature_extraction.firstconv.2."),
    (r"^feature_extraction\.(layer[1-4]\.\d+)\.conv1\.0\.", r"feature_extraction.\1.conv1."),
    (r"^feature_extraction\.(layer[1-4]\.\d+)\.(conv2|downsample)\.", r"feature_extraction.\1.\2."),
    (r"^feature_extraction\.(branch[1-4])\.1\.", r"feature_extraction.\1.1."),
    (r"^feature_extraction\.lastconv\.0\.", "feature_extraction.lastconv.0."),
    (r"^feature_extraction\.lastconv\.2\.", "feature_extraction.lastconv.1."),
    # 3D stem: dres0 = convbn, ReLU, convbn, ReLU; dres1 = convbn, ReLU, convbn
    (r"^dres0\.0\.", "stem.0."),
    (r"^dres0\.2\.", "stem.1."),
    (r"^dres1\.0\.", "stem_residual.0."),
    (r"^dres1\.2\.", "stem_residual.1."),
    # hourglasses dres2..dres4 -> hourglasses.0..2
    (r"^dres([234])\.conv1\.0\.", r"hourglasses.<\1>.encode1."),
    (r"^dres([234])\.conv2\.", r"hourglasses.<\1>.merge1."),
    (r"^dres([234])\.conv3\.0\.", r"hourglasses.<\1>.encode2."),
    (r"^dres([234])\.conv4\.0\.", r"hourglasses.<\1>.bottleneck."),
    (r"^dres([234])\.conv5\.", r"hourglasses.<\1>.decode1."),
    (r"^dres([234])\.conv6\.", r"hourglasses.<\1>.decode2."),
    # score heads classif1..3 -> heads.0..2 (convbn, ReLU, Conv3d)
    (r"^classif([123])\.0\.", r"heads.<\1>.0."),
    (r"^classif([123])\.2\.", r"heads.<\1>.1."),
)
_HOURGLASS_OFFSET = {"dres": 2, "classif": 1}


def _is_official(names: list[str]) -> bool:
    return any(n.startswith(("dres0.", "classif1.")) for n in names)


def from_official_psmnet_names(state_dict: Mapping[str, torch.Tensor],
                               path: str | os.PathLike[str] = "checkpoint") -> dict[str, torch.Tensor]:
    """Rename an official PSMNet state dict (``module.`` prefixes allowed) to our layout.

    Names already in our layout (a state dict of :class:`PSMNet`) pass through unchanged.  An
    official name that no rule maps raises :class:`DeepPrunerInputError` naming ``path``.
    """
    stripped = {(k[len("module."):] if k.startswith("module.") else k): v for k, v in state_dict.items()}
    if not _is_official(list(stripped)):
        return stripped
    renamed: dict[str, torch.Tensor] = {}
    for key, value in stripped.items():
        for pattern, replacement in OFFICIAL_NAME_MAP:
            match = re.match(pattern, key)
            if match is None:
                continue
            new = match.expand(replacement) + key[match.end():]
            offset = _HOURGLASS_OFFSET["dres" if key.startswith("dres") else "classif"]
            new = re.sub(r"<(\d)>", lambda m: str(int(m.group(1)) - offset), new)
            renamed[new] = value
            break
        else:
            raise DeepPrunerInputError(f"{path}: weights do not fit PSMNet: unknown official tensor {key}")
    return renamed


def load_psmnet_weights(model: PSMNet, path: str | os.PathLike[str]) -> None:
    """Load an official PSMNet checkpoint (or a PSMNet state dict of ours) into ``model``, strictly.

    Every tensor of the file must be used and every parameter and batch-norm statistic of the
    model given, with equal shapes (``num_batches_tracked`` counters, which the released file
    lacks, may be absent).  Errors are one-line :class:`DeepPrunerInputError`s naming the file.
    """
    data = read_checkpoint(path)
    state = data["state_dict"] if isinstance(data.get("state_dict"), Mapping) else data
    tensors = {k: v for k, v in state.items() if isinstance(v, torch.Tensor)}
    if not tensors:
        raise DeepPrunerInputError(f"{path}: checkpoint contains no weight tensors")
    tensors = from_official_psmnet_names(tensors, path)
    own = model.state_dict()
    # The released file lacks the batch norms' num_batches_tracked counters.
    optional = frozenset(k for k in own if k.endswith("num_batches_tracked"))
    check_state_fits(tensors, own, path, "PSMNet", optional)
    full = {k: (tensors[k] if k in tensors else own[k]).to(own[k].dtype) for k in own}
    model.load_state_dict(full, strict=True)
    model.weights_source = str(path)


def load_psmnet(weights: str | os.PathLike[str] | None = None, device: str | torch.device = "cpu",
                config: PSMNetConfig | None = None) -> PSMNet:
    """A PSMNet in eval mode, with weights from ``weights`` (else random, as ``weights_source`` says)."""
    model = PSMNet(config)
    if weights is not None:
        load_psmnet_weights(model, weights)
    return model.to(device).eval()
