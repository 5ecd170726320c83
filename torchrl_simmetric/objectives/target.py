"""Deprecated module name: the fused soft update lives in :mod:`torchrl_simmetric.objectives.soft_update`
(this name is removed in 0.4)."""

import warnings

from torchrl_simmetric.objectives.soft_update import FusedSoftUpdate

warnings.warn(
    "torchrl_simmetric.objectives.target is renamed torchrl_simmetric.objectives.soft_update; "
    "import FusedSoftUpdate from there (or from torchrl_simmetric.objectives). The old name goes in 0.4.",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = ["FusedSoftUpdate"]
