"""Former home of the pretraining loop and of the precision helpers, kept so that old imports
work: the loop is :mod:`torchrl_simmetric.pretrain.loop`, the precision helpers
:mod:`torchrl_simmetric.precision`."""

from torchrl_simmetric.precision import AUTOCAST_CHOICES, autocast_context, resolve_autocast
from torchrl_simmetric.pretrain.loop import Stage, train_stage

__all__ = ["AUTOCAST_CHOICES", "Stage", "autocast_context", "resolve_autocast", "train_stage"]
