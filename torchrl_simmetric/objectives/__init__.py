"""TorchRL losses: single-step (inverse dynamics) and multi-step (recursive metric)."""

from torchrl_simmetric.objectives.inverse_dynamics import InverseDynamicsLoss
from torchrl_simmetric.objectives.recursive_metric import TARGETS, RecursiveMetricLoss, reduce_actions
from torchrl_simmetric.objectives.target import FusedSoftUpdate

__all__ = ["TARGETS", "FusedSoftUpdate", "InverseDynamicsLoss", "RecursiveMetricLoss", "reduce_actions"]
