"""DeepPruner: fast stereo disparity with per-pixel uncertainty (Duggal et al., ICCV 2019)."""

from .config import PRESETS, DeepPrunerConfig, PatchMatchConfig
from .errors import DeepPrunerInputError
from .model import DeepPruner, DeepPrunerOutput, load_model

__version__ = "0.1.0"

__all__ = ["PRESETS", "DeepPruner", "DeepPrunerConfig", "DeepPrunerInputError", "DeepPrunerOutput",
           "PatchMatchConfig", "load_model", "__version__"]
