"""Classical stereo matching: semi-global matching (:mod:`~deeppruner.classical.sgm`, its disparity
selection in :mod:`~deeppruner.classical.winners`), a candidate of the learned fusion and a
baseline to compare the networks with.

May import: ``errors``.
"""

from .sgm import SGMConfig, semi_global_matching

__all__ = ["SGMConfig", "semi_global_matching"]
