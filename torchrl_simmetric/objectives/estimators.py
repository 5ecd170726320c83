"""Target estimators of :class:`~torchrl_simmetric.objectives.RecursiveMetricLoss`: how the
future term ``W_a`` of eq. 2 is estimated for a batch (``RecursiveMetricLoss(targets=...)``).

An estimator owns what it reads from the batch (:meth:`TargetEstimator.in_keys`), what it
encodes with the target encoder phi_bar and the base encoder psi (:meth:`~TargetEstimator.inputs`),
the future term built from those encodings (:meth:`~TargetEstimator.future`,
:meth:`~TargetEstimator.target`) and any loss term of its own (``loss_forward`` of the latent
model), the way TorchRL's losses take a value estimator. The strings ``"latent_model"``,
``"successors"``, ``"same_action"`` and ``"coupled_walk"`` stay as shorthands for the four
estimators here. The derivations (why each is eq. 2, and its bias) are on the docs' objectives page.

A new estimator subclasses :class:`TargetEstimator` and overrides what differs; the loss
calls it with itself as the first argument (for ``gamma``, ``num_actions``, the action
reduction and the pairwise distance), so no edit of the loss is needed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_simmetric.objectives._inputs import key_str

if TYPE_CHECKING:  # pragma: no cover
    from torchrl_simmetric.objectives.recursive_metric import RecursiveMetricLoss

__all__ = [
    "CoupledWalkTargets",
    "Future",
    "LatentModelTargets",
    "SameActionTargets",
    "SuccessorTargets",
    "TargetEstimator",
    "make_estimator",
]

_TRANSITIONS = ("deterministic", "gaussian")


def reduce_actions(per_action: torch.Tensor, reduction: str | Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """The action reduction Phi of eq. 2 over the last dimension (one entry per action)."""
    if reduction == "mean":  # the paper's choice: the uniform policy's expectation
        return per_action.mean(-1)
    if reduction == "max":  # bisimulation's worst case
        return per_action.amax(-1)
    return reduction(per_action)


@dataclass
class Future:
    """What a target needs of one set of ``N`` states, computed without gradient.

    ``base`` is psi of the states ``[N, Dpsi]`` (``None`` with a ``base_distance``); the
    rest is the estimator's: ``next`` the next target latents per action ``[A', N, D]``
    (``A' = 1`` for one action per state), ``next_std`` their std ``[A, N, D]`` (a Gaussian
    model), ``walk_base`` psi along a walk ``[n - 1, N, Dpsi]``, ``walk_end`` phi_bar at the
    walk's end ``[N, D]``, ``action`` the state's own action ``[N]``.
    """

    base: torch.Tensor | None
    next: torch.Tensor | None = None
    next_std: torch.Tensor | None = None
    walk_base: torch.Tensor | None = None
    walk_end: torch.Tensor | None = None
    action: torch.Tensor | None = None

    def head(self, rows: int) -> Future:
        """The same for the first ``rows`` states only."""

        def cut(t, dim):
            return None if t is None else t.narrow(dim, 0, rows)

        return Future(
            base=cut(self.base, 0),
            next=cut(self.next, 1),
            next_std=cut(self.next_std, 1),
            walk_base=cut(self.walk_base, 1),
            walk_end=cut(self.walk_end, 0),
            action=cut(self.action, 0),
        )


class TargetEstimator:
    """How ``W_a(x, y)`` of eq. 2 is estimated; the base class estimates it from the next
    target latents of every action in ``Future.next`` (the l1 distance of deterministic next
    states) and reduces ``(1 - gamma) C + gamma W_a`` over actions with the loss's reduction.

    Subclasses set :attr:`name` and override :meth:`inputs` and :meth:`future` (what to
    encode, and how the encodings become a :class:`Future`), and where they differ
    :meth:`target`, :meth:`pair_mask`, :meth:`losses`, :meth:`check`.
    """

    #: The shorthand string (``targets=<name>``) and the name in messages.
    name = "custom"
    #: Whether the batch's actions are read (decoded to int64 indices by the loss).
    reads_actions = False
    #: The latent model trained beside phi, if the estimator has one (registered by the loss
    #: as ``loss.forward_model``).
    forward_model: nn.Module | None = None

    # ------------------------------------------------------------------ contract
    def check(self, loss: RecursiveMetricLoss) -> None:
        """Refuse a loss this estimator cannot serve (called once by the loss's constructor)."""

    def in_keys(self, keys) -> list[NestedKey]:
        """The batch entries read beyond the observation, action and next observation."""
        return []

    def out_keys(self) -> list[str]:
        """The loss terms :meth:`losses` adds."""
        return []

    def inputs(
        self, loss: RecursiveMetricLoss, tensordict: TensorDictBase, obs: torch.Tensor, first: bool, root: NestedKey
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Beyond ``obs`` itself, what to encode for one set of states (``first``: the batch,
        not a partner set; ``root``: where the set sits in the batch): the extra inputs of
        phi_bar and of psi, each a list of ``[N_i, ...]`` observation tensors."""
        raise NotImplementedError(f"{type(self).__name__} must define inputs()")

    def future(
        self,
        loss: RecursiveMetricLoss,
        tensordict: TensorDictBase,
        obs: torch.Tensor,
        zbar: list[torch.Tensor],
        psi: list[torch.Tensor | None],
        first: bool,
    ) -> tuple[Future, torch.Tensor | None]:
        """The :class:`Future` of a set from its encodings (``zbar``: phi_bar of ``obs`` and
        of the extra phi inputs; ``psi``: psi of ``obs`` and of the extra psi inputs), and
        for the batch, anything :meth:`losses` needs (or ``None``)."""
        raise NotImplementedError(f"{type(self).__name__} must define future()")

    def transition_distance(
        self, loss: RecursiveMetricLoss, x: Future, y: Future, perm: torch.Tensor | None
    ) -> torch.Tensor:
        """W between the next latents of each action, ``[A, ...]``: under l1, W1 between two
        deterministic next states is their l1 distance."""
        return loss._pairwise(x.next, y.next, perm)

    def target(
        self,
        loss: RecursiveMetricLoss,
        base: torch.Tensor,
        x: Future,
        y: Future,
        perm: torch.Tensor | None,
        scale: torch.Tensor,
    ) -> torch.Tensor:
        """``d_hat`` of the pairs from C (``base``, already divided by ``scale``)."""
        gamma = loss.gamma
        nxt = self.transition_distance(loss, x, y, perm).movedim(0, -1)  # [..., A]
        if base.dim() == nxt.dim() - 1:
            base = base.unsqueeze(-1)
        return reduce_actions((1.0 - gamma) * base + gamma * nxt, loss.action_reduction)

    def pair_mask(
        self, loss: RecursiveMetricLoss, tensordict: TensorDictBase, batch: int, perm: torch.Tensor | None
    ) -> torch.Tensor | None:
        """Which pairs are trained (``None``: all)."""
        return None

    def losses(
        self, loss: RecursiveMetricLoss, tensordict: TensorDictBase, z_target: torch.Tensor, extra
    ) -> dict[str, torch.Tensor]:
        """The estimator's own loss terms (``extra`` is what :meth:`future` returned)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class LatentModelTargets(TargetEstimator):
    """The paper's eq. 4: ``W_a = ||P(phi_bar(x), a) - P(phi_bar(y), a)||_1`` with a latent
    forward model ``P`` trained beside phi on target latents (``loss_forward``: MSE to
    phi_bar(x'); no gradient reaches an encoder).

    Args:
        forward_model: ``(z [N, D], action int64 [N]) -> z' [N, D]``, or ``(mean, std)`` for
            ``transition="gaussian"`` (:class:`~torchrl_simmetric.modules.ForwardModel`,
            :class:`~torchrl_simmetric.modules.GaussianForwardModel`).
        transition: ``"deterministic"`` (the paper: W is the l1 distance of the predictions)
            or ``"gaussian"`` (the closed-form W2 between diagonal Gaussians; ``loss_forward``
            is their negative log-likelihood).
    """

    name = "latent_model"
    reads_actions = True

    def __init__(self, forward_model: nn.Module, transition: str = "deterministic"):
        if forward_model is None:
            raise ValueError("targets='latent_model' needs a forward_model (the latent P of eq. 4).")
        if transition not in _TRANSITIONS:
            raise ValueError(f"transition must be one of {list(_TRANSITIONS)}, got {transition!r}.")
        self.forward_model = forward_model
        self.transition = transition

    def out_keys(self) -> list[str]:
        return ["loss_forward"]

    def inputs(self, loss, tensordict, obs, first, root):
        if not first:
            return [], []
        return [loss._read(tensordict, "next_observation", "the next observations P learns", root)], []

    def predict(self, loss: RecursiveMetricLoss, z_target: torch.Tensor):
        """P(phi_bar(x), a) for every action: ``[A, N, D]`` (and the std, or ``None``)."""
        batch, dim = z_target.shape
        actions = torch.arange(loss.num_actions, device=z_target.device)
        z_rep = z_target.unsqueeze(0).expand(loss.num_actions, batch, dim).reshape(-1, dim)
        out = loss.forward_model(z_rep, actions.repeat_interleave(batch))
        if self.transition == "deterministic":
            return out.reshape(loss.num_actions, batch, dim), None
        mean, std = (t.reshape(loss.num_actions, batch, dim) for t in out)
        return mean, std

    def future(self, loss, tensordict, obs, zbar, psi, first):
        nxt, std = self.predict(loss, zbar[0])
        return Future(base=psi[0], next=nxt, next_std=std), (zbar[1] if first else None)

    def transition_distance(self, loss, x, y, perm):
        if self.transition == "deterministic":
            return loss._pairwise(x.next, y.next, perm)
        # Closed-form W2 between diagonal Gaussians: sqrt(|mu1 - mu2|^2 + |s1 - s2|^2).
        sq = loss._pairwise(x.next, y.next, perm, p=2.0).pow(2) + loss._pairwise(
            x.next_std, y.next_std, perm, p=2.0
        ).pow(2)
        return sq.clamp_min(0).sqrt()

    def losses(self, loss, tensordict, z_target, extra):
        z_target_next = extra
        prediction = loss.forward_model(z_target, loss._action(tensordict))
        if self.transition == "deterministic":
            return {"loss_forward": F.mse_loss(prediction.float(), z_target_next.float())}
        mean, std = prediction
        return {"loss_forward": F.gaussian_nll_loss(mean.float(), z_target_next.float(), std.float().pow(2))}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({type(self.forward_model).__name__}, transition={self.transition!r})"


class SuccessorTargets(TargetEstimator):
    """eq. 2 for deterministic dynamics with no model to learn: the batch carries the true next
    observation of every action, ``("successors", "observation")`` ``[B, A, ...]``, and
    ``W_a = ||phi_bar(x'_a) - phi_bar(y'_a)||_1``."""

    name = "successors"

    def in_keys(self, keys) -> list[NestedKey]:
        return [keys.successors]

    def inputs(self, loss, tensordict, obs, first, root):
        n = obs.shape[0]
        succ = loss._read(tensordict, "successors", "the next observation of every action, targets='successors'", root)
        if succ.shape[:2] != (n, loss.num_actions) or succ.shape[2:] != obs.shape[1:]:
            raise ValueError(
                f"{key_str(loss.tensor_keys.successors)} must be [B, num_actions, *observation] = [{n}, "
                f"{loss.num_actions}, {', '.join(map(str, obs.shape[1:]))}], got {tuple(succ.shape)}."
            )
        return [succ.transpose(0, 1).reshape(n * loss.num_actions, *obs.shape[1:])], []

    def future(self, loss, tensordict, obs, zbar, psi, first):
        return Future(base=psi[0], next=zbar[1].reshape(loss.num_actions, obs.shape[0], -1)), None


class SameActionTargets(TargetEstimator):
    """Pairs whose stored actions are equal, with ``W = ||phi_bar(x') - phi_bar(y')||_1`` from
    the data's own next observations; the other pairs are not trained and no reduction is
    applied. The fixed point weighs action ``a`` by ``pi(a|x) pi(a|y)`` of the behaviour
    policy: the paper's uniform mean only for uniform data (epsilon 1)."""

    name = "same_action"
    reads_actions = True

    def inputs(self, loss, tensordict, obs, first, root):
        why = "the data's next observations, targets='same_action'"
        return [loss._read(tensordict, "next_observation", why, root)], []

    def future(self, loss, tensordict, obs, zbar, psi, first):
        # a pair's action is the batch sample's
        return Future(base=psi[0], next=zbar[1].unsqueeze(0), action=loss._action(tensordict) if first else None), None

    def target(self, loss, base, x, y, perm, scale):
        gamma = loss.gamma
        nxt = self.transition_distance(loss, x, y, perm).movedim(0, -1)  # [..., 1]
        if base.dim() == nxt.dim():  # an action-dependent C: the pair's own action
            a = x.action
            pair_action = a.unsqueeze(-1).expand(len(a), len(a)) if perm is None else a
            base = base.gather(-1, pair_action.unsqueeze(-1)).squeeze(-1)
        return (1.0 - gamma) * base + gamma * nxt.squeeze(-1)

    def pair_mask(self, loss, tensordict, batch, perm):
        action = loss._action(tensordict)
        return (action.unsqueeze(-1) == action.unsqueeze(0)) if perm is None else (action == action[perm])


class CoupledWalkTargets(TargetEstimator):
    """An unbiased sample of the fixed point's target from coupled random walks: the batch
    carries ``("walk", "observation")`` ``[B, n, ...]``, each state moved for ``n`` steps by one
    uniformly random action sequence shared by the batch, and ``d_hat = (1 - gamma) sum_{t<n}
    gamma^t C(x_t, y_t) + gamma^n ||phi_bar(x_n) - phi_bar(y_n)||_1``. Only for the mean action
    reduction and a base encoder. With ``("walk", "action")`` ``[B, n]`` in the batch, several
    sequences may share it: only pairs walked by the same sequence are trained.

    Args:
        steps: the walk length ``n`` the batches must carry (``None``: whatever they carry).
    """

    name = "coupled_walk"

    def __init__(self, steps: int | None = None):
        if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
            raise ValueError(f"steps must be a positive int or None, got {steps!r}.")
        self.steps = None if steps is None else int(steps)

    def check(self, loss) -> None:
        if loss.action_reduction != "mean":
            raise ValueError(
                "targets='coupled_walk' samples the uniform policy's walks, which is eq. 2 with "
                "action_reduction='mean' only; use targets='successors' for other reductions."
            )
        if loss.base_distance is not None:
            raise ValueError(
                "a base_distance callable gives C for the batch's own pairs only; coupled_walk "
                "targets and partners need C of other states: pass base_encoder instead."
            )

    def in_keys(self, keys) -> list[NestedKey]:
        return [keys.walk]

    def inputs(self, loss, tensordict, obs, first, root):
        n = obs.shape[0]
        walk = loss._read(tensordict, "walk", "states along a coupled random walk, targets='coupled_walk'", root)
        if walk.dim() != obs.dim() + 1 or walk.shape[0] != n or walk.shape[1] < 1 or walk.shape[2:] != obs.shape[1:]:
            raise ValueError(
                f"{key_str(loss.tensor_keys.walk)} must be [B, n >= 1, *observation], got {tuple(walk.shape)}."
            )
        if self.steps is not None and walk.shape[1] != self.steps:
            raise ValueError(
                f"{key_str(loss.tensor_keys.walk)} holds walks of {walk.shape[1]} steps but the estimator was built "
                f"with CoupledWalkTargets(steps={self.steps}): sample walks of that length or pass steps=None."
            )
        steps = walk.transpose(0, 1)  # [n, B, ...]
        return [steps[-1]], [steps[:-1].reshape(-1, *obs.shape[1:])]  # phi_bar(x_n); C along steps 1 .. n-1

    def future(self, loss, tensordict, obs, zbar, psi, first):
        return Future(base=psi[0], walk_end=zbar[1], walk_base=psi[1].reshape(-1, obs.shape[0], psi[1].shape[-1])), None

    def target(self, loss, base, x, y, perm, scale):
        gamma = loss.gamma
        target = (1.0 - gamma) * base
        for t, (bx, by) in enumerate(zip(x.walk_base, y.walk_base), start=1):
            target = target + (1.0 - gamma) * gamma**t * loss._pairwise(bx, by, perm) / scale
        n = len(x.walk_base) + 1
        return target + gamma**n * loss._pairwise(x.walk_end, y.walk_end, perm)

    def pair_mask(self, loss, tensordict, batch, perm):
        seq = tensordict.get(loss.tensor_keys.walk_action, None)
        if seq is None:
            return None
        seq = seq.reshape(batch, -1)  # pairs walked by the same actions
        same = (seq.unsqueeze(1) == seq.unsqueeze(0)).all(-1) if perm is None else (seq == seq[perm]).all(-1)
        return None if bool(same.all()) else same

    def __repr__(self) -> str:
        return f"{type(self).__name__}(steps={self.steps})"


#: The shorthand strings of ``targets=`` and their estimators.
ESTIMATORS = {
    "latent_model": LatentModelTargets,
    "successors": SuccessorTargets,
    "same_action": SameActionTargets,
    "coupled_walk": CoupledWalkTargets,
}


def make_estimator(
    targets: str | TargetEstimator, forward_model: nn.Module | None = None, transition: str = "deterministic"
) -> TargetEstimator:
    """The estimator a ``targets=`` value names (an estimator object is returned as it is);
    ``forward_model`` and ``transition`` are the shorthand's arguments of
    :class:`LatentModelTargets` and are refused with any other estimator."""
    if isinstance(targets, TargetEstimator):
        if forward_model is not None or transition != "deterministic":
            raise ValueError(
                f"targets={targets!r} is an estimator object: pass the forward model and transition to "
                "LatentModelTargets(forward_model, transition=...) rather than to the loss."
            )
        return targets
    if not isinstance(targets, str) or targets not in ESTIMATORS:
        raise ValueError(
            f"targets must be one of {list(ESTIMATORS)} or a TargetEstimator (e.g. SuccessorTargets()), "
            f"got {targets!r}."
        )
    if transition not in _TRANSITIONS:
        raise ValueError(f"transition must be one of {list(_TRANSITIONS)}, got {transition!r}.")
    if targets == "latent_model":
        return LatentModelTargets(forward_model, transition)
    if forward_model is not None:
        raise ValueError(
            f"targets={targets!r} uses no forward model: pass forward_model=None (only "
            "targets='latent_model' learns one)."
        )
    if transition == "gaussian":
        raise ValueError("transition='gaussian' is a property of the latent model: use targets='latent_model'.")
    return ESTIMATORS[targets]()
