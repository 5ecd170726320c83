"""TorchRL losses: single-step (inverse dynamics) and multi-step (recursive metric).

The paper in the code (equation numbers of ../shared/paper.txt, Sec. 3-4 and app. A.2):

============================  ==========================================================================
paper                         code
============================  ==========================================================================
eq. 1 (bisimulation metric)   ``RecursiveMetricLoss(action_reduction="max")`` with a reward-based C
eq. 2 (the metric d)          ``analysis.exact_recursive_metric`` (tabular fixed point);
                              ``analysis.fidelity_yardstick`` (phi against it)
C(x, y, a)                    ``RecursiveMetricLoss._cost``: ``||psi(x) - psi(y)||_1`` (``base_encoder``)
                              or ``base_distance``; ``base_scale="batch_mean"`` divides by its mean
W_1(P(.|x,a), P(.|y,a))       ``RecursiveMetricLoss._transition_distance`` (l1 for deterministic P,
                              closed-form W2 for ``transition="gaussian"``)
Phi (reduction over a)        ``reduce_actions`` (``action_reduction``: mean, the paper; max; a callable)
eq. 3 (L_theta)               ``RecursiveMetricLoss.forward``: ``loss_metric`` (``distance_loss="mse"``)
eq. 4 (d_hat)                 ``RecursiveMetricLoss._target`` / ``target_distance``; W from ``targets=``,
                              an estimator of ``objectives.estimators`` (``LatentModelTargets``: eq. 4)
P_hat, its MSE loss           ``modules.ForwardModel``; ``loss_forward`` (on target latents only)
eq. 5 (L_mu, inverse dyn.)    ``InverseDynamicsLoss`` with ``modules.InverseDynamicsHead`` (ID)
Algorithm 1                   ``pretrain.loop.train_stage`` running ``pretrain.multi_step_stage``
                              (steps numbered in ``train_stage``'s docstring)
target theta_bar, tau         ``FusedSoftUpdate`` (TorchRL ``SoftUpdate`` semantics), ``multi_step.tau``
app. A.2 settings             ``pretrain.PretrainSettings`` (``# paper:`` comments): gamma 0.75, batch 128,
                              lr 1e-4 (phi) / 2e-4 (psi), tau 0.005, 500k steps (``preset=paper``)
============================  ==========================================================================
"""

from torchrl_simmetric.objectives.estimators import (
    CoupledWalkTargets,
    LatentModelTargets,
    SameActionTargets,
    SuccessorTargets,
    TargetEstimator,
)
from torchrl_simmetric.objectives.inverse_dynamics import InverseDynamicsLoss
from torchrl_simmetric.objectives.reconstruction import ReconstructionLoss
from torchrl_simmetric.objectives.recursive_metric import TARGETS, RecursiveMetricLoss, reduce_actions
from torchrl_simmetric.objectives.soft_update import FusedSoftUpdate

__all__ = [
    "TARGETS",
    "CoupledWalkTargets",
    "FusedSoftUpdate",
    "InverseDynamicsLoss",
    "LatentModelTargets",
    "ReconstructionLoss",
    "RecursiveMetricLoss",
    "SameActionTargets",
    "SuccessorTargets",
    "TargetEstimator",
    "reduce_actions",
]
