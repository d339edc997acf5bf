"""Training configuration and learning-rate schedules.

Recipe (defaults of :class:`TrainConfig`, paper section 4 and the released training scripts)
-------------------------------------------------------------------------------------------
* Adam, beta = (0.9, 0.999); random 256x512 crops; ImageNet normalisation; the paper's loss
  (``deeppruner.losses``, lambda 0.315, gamma 2.4) over pixels with 0 < d < 192; batch 16.
* ``schedule="sceneflow"``: base lr 1e-3 for 64 epochs.  The paper says the rate is
  "decayed by 0.0003 after every 20 epochs"; we read that literally as a *subtractive* step:
  ``lr = base - 0.3 * base * floor(epoch / 20)`` -> 1e-3, 7e-4, 4e-4, 1e-4, and never below
  ``0.1 * base`` (the last value, which a fourth decrement would otherwise drive negative).
  (The released script uses 1e-3, 7e-4, 3e-4, 1e-4, i.e. a different third step.)
* ``schedule="kitti"`` (fine-tuning): base lr 1e-4, halved (5e-5) after 500 epochs, 1040
  epochs, batch-norm layers in eval mode (frozen running statistics) after 800 epochs.
* Fast KITTI fine-tuning (``load_train_config("fast-kitti")``) uses batch 64, as the paper's
  Fast KITTI model did; ``batch_size`` is per process, so under DDP with N processes pass
  ``--batch-size 64/N`` to keep the paper's global batch.
* Augmentation: the paper's random crop and ImageNet normalisation only.  The extras of
  :class:`deeppruner.data.StereoTorchDataset` are opt-in: asymmetric colour jitter
  (``color_jitter``, ``--color-jitter``) and the right-image occlusion patch
  (``occlusion_patch``, ``--occlusion-patch``); ``augment=False`` switches both off whatever
  they say.

Where we still differ from the paper (documented, not hidden)
--------------------------------------------------------------
* KITTI: the paper fine-tuned on the combined KITTI 2012 + 2015 training pairs (394) with 40
  of them held out for validation, without saying which 40.  ``split="combined"`` trains on
  all 394 and holds none out; to hold pairs out, train on ``kitti2015 --split train`` (ids
  0-159) and validate on ``--val-split val`` (ids 160-199, 40 pairs), or pass a reader.
* SceneFlow lr steps: see the schedule above (the paper's text and the released script
  differ; we follow the text).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from ..data.synthetic.config import LATEST_VERSION, check_options, str_tuple
from ..errors import DeepPrunerInputError
from ..network.config import PRESETS, DeepPrunerConfig
from ..network.losses import LOSSES

SCHEDULES: tuple[str, ...] = ("sceneflow", "kitti")
PAPER_BATCH_SIZES: dict[str, int] = {"fast-kitti": 64}
"""Presets whose paper recipe has another batch than :class:`TrainConfig`'s default 16."""
_SCHEDULE_DEFAULTS = {  # base lr, epochs, epoch after which batch norm is frozen
    "sceneflow": (1e-3, 64, None),
    "kitti": (1e-4, 1040, 800),
}


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint was kept."""


# --------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (the paper's recipe by default).

    ``model`` overrides fields of the ``preset``'s :class:`DeepPrunerConfig` (a plain dict, as
    in a JSON config file).  ``lr``, ``epochs`` and ``freeze_bn_after`` of ``None`` take the
    ``schedule``'s values.  ``max_steps`` stops earlier than ``epochs``.  ``synthetic_*`` only
    apply to ``dataset="synthetic"`` without a ``root`` (pairs generated on the fly);
    ``synthetic_options`` overrides other :class:`~deeppruner.data.synthetic.SyntheticConfig`
    fields (e.g. ``{"thin_structures": False}``, checked by
    :func:`~deeppruner.data.synthetic.check_options`), for ablations of the generator's parts.
    Several ``synthetic_version`` values train on an equal mix of those generator versions.
    Several ``synthetic_size`` pairs ``((H, W), (H, W), ...)`` train on an equal mix of pairs
    generated at those sizes (a size listed twice gets twice the share), each part from its own
    seed, so a crop of one size sees the disparity range of a wider generated view too.

    ``init_features`` copies a PSMNet checkpoint's feature extractor in
    (:func:`deeppruner.network.weights.load_psmnet_features`, after ``init``);
    ``freeze_features`` keeps the feature extractor fixed (no gradients, batch norm in eval
    mode) and ``freeze_feature_bn`` only its batch-norm statistics, so pretrained statistics
    survive small batches.  ``bf16`` trains under bfloat16 autocast on the CPU (needs
    AVX512-BF16 or AMX); disparities, PatchMatch samples and the loss stay float32.

    ``accumulate`` sums the gradients of that many consecutive batches of ``batch_size`` into
    one optimiser step, weighted by their valid pixels, so the step equals one batch of
    ``batch_size * accumulate`` pairs (training-mode batch norm still sees ``batch_size``).
    Steps, epochs and the global batch count accumulated batches.

    ``snapshot_every`` (0: never) keeps the weights of every that many steps as
    ``<out>/snapshots/step_<N>.pt``, for choosing or averaging (``deeppruner average``).
    """

    preset: str = "best-sceneflow"
    model: Mapping[str, Any] = field(default_factory=dict)
    dataset: str = "sceneflow"
    root: str | None = None
    split: str | None = None
    val_dataset: str | None = None
    val_root: str | None = None
    val_split: str | None = None
    val_limit: int | None = 50
    val_every: int = 0
    out: str = "runs/train"
    schedule: str = "sceneflow"
    epochs: int | None = None
    max_steps: int | None = None
    batch_size: int = 16
    accumulate: int = 1
    lr: float | None = None
    betas: tuple[float, float] = (0.9, 0.999)
    crop: tuple[int, int] = (256, 512)
    loss: str = "paper"
    max_disp: float = 192.0
    augment: bool = True
    color_jitter: bool = False
    occlusion_patch: bool = False
    freeze_bn: bool = False
    freeze_bn_after: int | None = None
    sync_bn: bool = False
    amp: bool = True
    checkpoint_every: int = 500
    snapshot_every: int = 0
    log_every: int = 10
    num_workers: int = 4
    seed: int = 1
    init: str | None = None
    init_features: str | None = None
    freeze_features: bool = False
    freeze_feature_bn: bool = False
    bf16: bool = False
    synthetic_count: int = 2000
    synthetic_size: tuple[int, int] | tuple[tuple[int, int], ...] = (256, 512)
    synthetic_seed: int = 1
    synthetic_version: int | tuple[int, ...] | None = None
    synthetic_textures: tuple[str, ...] = ()
    synthetic_texture_dirs: tuple[str, ...] = ()
    synthetic_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise DeepPrunerInputError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        if self.schedule not in SCHEDULES:
            raise DeepPrunerInputError(f"unknown schedule {self.schedule!r}; choose one of {', '.join(SCHEDULES)}")
        if self.loss not in LOSSES:
            raise DeepPrunerInputError(f"unknown loss {self.loss!r}; choose one of {', '.join(LOSSES)}")
        for name in ("batch_size", "accumulate", "checkpoint_every", "log_every"):
            if getattr(self, name) <= 0:
                raise DeepPrunerInputError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("epochs", "max_steps"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise DeepPrunerInputError(f"{name} must be positive, got {value}")
        if self.lr is not None and not self.lr > 0:
            raise DeepPrunerInputError(f"lr must be positive, got {self.lr}")
        if self.snapshot_every < 0:
            raise DeepPrunerInputError(f"snapshot_every must be >= 0, got {self.snapshot_every}")
        if self.num_workers < 0:
            raise DeepPrunerInputError(f"num_workers must be >= 0, got {self.num_workers}")
        if len(self.crop) != 2 or min(self.crop) <= 0:
            raise DeepPrunerInputError(f"crop must be two positive sizes (H W), got {self.crop}")
        # Normalise JSON lists to tuples so configs compare equal after a round trip.
        object.__setattr__(self, "crop", tuple(int(v) for v in self.crop))
        object.__setattr__(self, "synthetic_size", _sizes(self.synthetic_size))
        object.__setattr__(self, "betas", tuple(float(v) for v in self.betas))
        # The synthetic generator's texture fields, normalised as SyntheticConfig does.
        object.__setattr__(self, "synthetic_textures", str_tuple(self.synthetic_textures))
        object.__setattr__(self, "synthetic_texture_dirs", str_tuple(self.synthetic_texture_dirs))
        object.__setattr__(self, "synthetic_version", _versions(self.synthetic_version))
        object.__setattr__(self, "model", dict(self.model))
        if not isinstance(self.synthetic_options, Mapping):
            raise DeepPrunerInputError(f"synthetic_options must be an object of generator fields, got {self.synthetic_options!r}")
        object.__setattr__(self, "synthetic_options", check_options(self.synthetic_options))
        model_config = self.model_config()
        m, lo = model_config.size_multiple, model_config.min_size
        h, w = self.crop
        if h % m or w % m or h < lo or w < lo:
            raise DeepPrunerInputError(
                f"crop {h}x{w} does not fit DeepPruner-{model_config.variant}: H and W must be "
                f"multiples of {m} and at least {lo}")

    def model_config(self) -> DeepPrunerConfig:
        """The network configuration: the preset with ``model`` overrides applied."""
        base = DeepPrunerConfig.preset(self.preset).to_dict()
        extra = dict(self.model)
        if "patch_match" in extra:
            base["patch_match"] = {**base["patch_match"], **dict(extra.pop("patch_match"))}
        try:
            return DeepPrunerConfig.from_dict({**base, **extra})
        except (TypeError, ValueError) as exc:
            raise DeepPrunerInputError(f"model configuration: {exc}") from None

    @property
    def base_lr(self) -> float:
        """The learning rate before the schedule's decay."""
        return self.lr if self.lr is not None else _SCHEDULE_DEFAULTS[self.schedule][0]

    @property
    def total_epochs(self) -> int:
        """Number of epochs (the schedule's default unless ``epochs`` is set)."""
        return self.epochs if self.epochs is not None else _SCHEDULE_DEFAULTS[self.schedule][1]

    @property
    def bn_frozen_after(self) -> int | None:
        """Epoch from which batch norm runs in eval mode (None: never, unless ``freeze_bn``)."""
        if self.freeze_bn_after is not None:
            return self.freeze_bn_after
        return _SCHEDULE_DEFAULTS[self.schedule][2]

    def replace(self, **changes: Any) -> "TrainConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (also what checkpoints store)."""
        d = dataclasses.asdict(self)
        for key in ("crop", "synthetic_size", "betas", "synthetic_textures", "synthetic_texture_dirs"):
            d[key] = json.loads(json.dumps(d[key]))  # tuples (of tuples) as lists (of lists)
        if isinstance(self.synthetic_version, tuple):
            d["synthetic_version"] = list(self.synthetic_version)
        d["model"] = json.loads(json.dumps(dict(self.model)))
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        """Build from a dict of TrainConfig fields and, loose or under ``model``, model fields."""
        own = {f.name for f in dataclasses.fields(cls)}
        model_fields = {f.name for f in dataclasses.fields(DeepPrunerConfig)}
        kwargs: dict[str, Any] = {}
        model = dict(data.get("model") or {})
        for key, value in data.items():
            if key == "model":
                continue
            if key in own:
                kwargs[key] = value
            elif key in model_fields:
                model[key] = value
            else:
                raise DeepPrunerInputError(f"unknown training/model configuration field {key!r}")
        kwargs["model"] = model
        return cls(**kwargs)


def _sizes(value: Any) -> tuple[int, int] | tuple[tuple[int, int], ...]:
    """``synthetic_size`` normalised: one ``(H, W)``, or a tuple of two or more ``(H, W)`` pairs."""
    many = isinstance(value, (list, tuple)) and bool(value) and all(isinstance(v, (list, tuple)) for v in value)
    pairs = list(value) if many else [value]
    sizes = []
    for pair in pairs:
        if (not isinstance(pair, (list, tuple)) or len(pair) != 2
                or any(isinstance(v, bool) or not isinstance(v, int) or v <= 0 for v in pair)):
            raise DeepPrunerInputError(
                f"synthetic_size must be two positive sizes (H W) or a list of such pairs, got {value!r}")
        sizes.append((int(pair[0]), int(pair[1])))
    return tuple(sizes) if len(sizes) > 1 else sizes[0]


def _versions(value: Any) -> int | tuple[int, ...] | None:
    """``synthetic_version`` normalised: None, one version, or a tuple of two or more distinct ones."""
    if value is None:
        return None
    many = isinstance(value, (list, tuple))
    values = list(value) if many else [value]
    if not values or any(isinstance(v, bool) or not isinstance(v, int) for v in values):
        raise DeepPrunerInputError(f"synthetic_version must be a version number or a list of them, got {value!r}")
    bad = [v for v in values if not 1 <= v <= LATEST_VERSION]
    if bad:
        raise DeepPrunerInputError(f"synthetic_version {bad[0]} does not exist (1..{LATEST_VERSION})")
    if len(set(values)) != len(values):
        raise DeepPrunerInputError(f"synthetic_version lists a version twice: {value!r}")
    return tuple(values) if len(values) > 1 else values[0]


def load_train_config(spec: str, **overrides: Any) -> TrainConfig:
    """A :class:`TrainConfig` from a preset name or a JSON file, with ``overrides`` applied.

    A preset name gives the paper's recipe for it (``*-kitti``: the KITTI fine-tuning schedule).
    A JSON file holds TrainConfig fields and/or DeepPrunerConfig fields (``"preset"`` selects the
    base network, default ``best-sceneflow``).  ``None`` overrides are ignored.
    """
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if spec in PRESETS:
        data: dict[str, Any] = {"preset": spec, "schedule": "kitti" if spec.endswith("kitti") else "sceneflow"}
        if spec in PAPER_BATCH_SIZES:
            data["batch_size"] = PAPER_BATCH_SIZES[spec]
    else:
        path = Path(spec)
        if not path.is_file():
            raise DeepPrunerInputError(f"{spec}: neither a preset ({', '.join(PRESETS)}) nor a JSON config file")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DeepPrunerInputError(f"{path}: not a readable JSON config ({exc})") from None
        if not isinstance(data, dict):
            raise DeepPrunerInputError(f"{path}: a JSON config must be an object of fields")
    if isinstance(data.get("synthetic_options"), Mapping) and "synthetic_options" in overrides:
        # Command-line generator options add to (and win over) the file's, field by field.
        overrides["synthetic_options"] = {**data["synthetic_options"], **overrides["synthetic_options"]}
    try:
        return TrainConfig.from_dict({**data, **overrides})
    except TypeError as exc:
        raise DeepPrunerInputError(f"{spec}: {exc}") from None


def sceneflow_lr_factor(epoch: int) -> float:
    """Multiplier of the base lr in the SceneFlow schedule: 1, 0.7, 0.4, then 0.1 (see module doc)."""
    return max(1.0 - 0.3 * (epoch // 20), 0.1)


def kitti_lr_factor(epoch: int) -> float:
    """Multiplier of the base lr in the KITTI fine-tuning schedule: 1, then 0.5 after 500 epochs."""
    return 1.0 if epoch < 500 else 0.5


LR_FACTORS: dict[str, Callable[[int], float]] = {"sceneflow": sceneflow_lr_factor, "kitti": kitti_lr_factor}
