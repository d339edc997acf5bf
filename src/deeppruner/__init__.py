"""DeepPruner: fast stereo disparity with per-pixel uncertainty (Duggal et al., ICCV 2019).

The public API is here (the network, its presets and options, :func:`load_model`); the
packages below it are laid out by role (README, "Development"):
``network`` (the paper) and ``nnf`` (PatchMatch library), ``data``, ``inference`` (the
product), ``evaluation``, ``training`` and ``cli``, with ``io`` and ``errors`` shared.
"""

from .errors import DeepPrunerInputError
from .network.config import PRESETS, DeepPrunerConfig, PatchMatchConfig
from .network.execution import ExecutionOptions
from .network.model import DeepPruner, DeepPrunerOutput, load_model
from .network.psmnet import PSMNet, PSMNetConfig

__version__ = "0.1.0"

__all__ = ["PRESETS", "DeepPruner", "DeepPrunerConfig", "DeepPrunerInputError", "DeepPrunerOutput",
           "ExecutionOptions", "PSMNet", "PSMNetConfig", "PatchMatchConfig", "load_model", "__version__"]
