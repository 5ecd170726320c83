"""The multi-step objective: recursive state similarity metrics, paper eqs. 2-4."""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from torch import nn

from torchrl_simmetric.objectives.common import TransitionLoss

__all__ = ["RecursiveMetricLoss", "reduce_actions"]

ActionReduction = Callable[[torch.Tensor], torch.Tensor]

_REDUCTIONS = ("mean", "max")
_PAIRS = ("all", "permutation")
_DISTANCE_LOSSES = ("mse", "smooth_l1")
_TRANSITIONS = ("deterministic", "gaussian")
_BASE_SCALES = ("none", "batch_mean")


def reduce_actions(per_action: torch.Tensor, reduction: str | ActionReduction) -> torch.Tensor:
    """The action reduction Phi of eq. 2 over the last dimension (one entry per action)."""
    if reduction == "mean":  # the paper's choice: the uniform policy's expectation
        return per_action.mean(-1)
    if reduction == "max":  # bisimulation's worst case
        return per_action.amax(-1)
    return reduction(per_action)


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}.")


class RecursiveMetricLoss(TransitionLoss):
    """Learn an encoder phi whose latent l1 distances follow a recursive state similarity
    metric (paper Sec. 4.1-4.2, Algorithm 1).

    For every pair (x, y) of a batch the target is (eq. 4)

        d_hat(x, y) = Phi_a [ (1 - gamma) C(x, y, a) + gamma W(P(phi_bar(x), a), P(phi_bar(y), a)) ]

    computed without gradient: ``C`` the base distance (by default the l1 distance of a frozen
    base encoder psi), ``P`` the latent forward model applied to the *target* encoder's
    latents for every action, ``W`` the l1 distance of the predicted latents (deterministic
    dynamics) or the closed-form W2 distance between diagonal Gaussians, ``Phi`` the action
    reduction. Then

    * ``loss_metric`` = mean over pairs of ``(||phi(x) - phi(y)||_1 - d_hat(x, y))^2``
      (eq. 3), with gradients into the online encoder only;
    * ``loss_forward`` = MSE of ``P(phi_bar(x), a)`` against ``phi_bar(x')`` (Gaussian negative
      log-likelihood for ``transition="gaussian"``), with gradients into the forward model only.

    The target encoder phi_bar is a TorchRL target parameter set, so
    ``SoftUpdate(loss, tau=0.005)`` is the exponential moving average of Algorithm 1.
    Optimise ``loss.encoder_network_params`` with ``loss_metric`` and
    ``loss.forward_model.parameters()`` with ``loss_forward`` (summing both and using one
    optimiser over ``loss.parameters()`` is equivalent, as their gradients do not overlap).

    Args:
        encoder: ``observation [B, ...] -> z [B, D]`` (phi).
        forward_model: ``(z [B, D], action int64 [B]) -> z' [B, D]``, or ``(mean, std)`` for
            ``transition="gaussian"``.

    Keyword Args:
        base_encoder: frozen encoder psi; ``C(x, y) = ||psi(x) - psi(y)||_1`` (the paper).
        base_distance: instead of ``base_encoder``, any ``C``: a callable taking the batch
            tensordict and returning ``[B, B]`` or, action-dependent, ``[B, B, num_actions]``.
        num_actions: size of the discrete action space (the forward model is evaluated for each).
        gamma: discount of eq. 2 (paper: 0.75).
        action_reduction: ``"mean"`` (paper), ``"max"`` (bisimulation-style), or a callable
            mapping per-action distances ``[..., num_actions]`` to ``[...]``, e.g. a
            policy-weighted mean ``lambda d: (d * weights).sum(-1)``.
        pairs: ``"all"`` (paper: every ordered pair of the batch, ``i == j`` included) or
            ``"permutation"`` (DBC-style: B pairs ``(i, perm(i))``).
        distance_loss: ``"mse"`` (paper eq. 3) or ``"smooth_l1"`` (the authors' released code).
        transition: ``"deterministic"`` (paper) or ``"gaussian"``.
        base_scale: ``"none"`` (paper) or ``"batch_mean"``: divide ``C`` by its batch mean,
            a scale-free target that keeps the metric's magnitude near 1 whatever psi's scale.

    Returns (``forward``):
        ``"loss_metric"``, ``"loss_forward"``, and detached diagnostics ``"target_distance"``
        (mean d_hat) and ``"latent_distance"`` (mean ``||phi(x) - phi(y)||_1``).
    """

    encoder_network: nn.Module
    encoder_network_params: TensorDictParams
    target_encoder_network_params: TensorDictParams

    def __init__(
        self,
        encoder: nn.Module,
        forward_model: nn.Module,
        *,
        base_encoder: nn.Module | None = None,
        base_distance: Callable[[TensorDictBase], torch.Tensor] | None = None,
        num_actions: int,
        gamma: float = 0.75,
        action_reduction: str | ActionReduction = "mean",
        pairs: str = "all",
        distance_loss: str = "mse",
        transition: str = "deterministic",
        base_scale: str = "none",
    ):
        super().__init__()
        if (base_encoder is None) == (base_distance is None):
            raise ValueError(
                "pass exactly one of base_encoder (C = l1 distance of a frozen encoder, the paper) "
                "or base_distance (a callable returning C for the batch)."
            )
        if not 0.0 < float(gamma) < 1.0:
            raise ValueError(f"gamma must lie in (0, 1), got {gamma!r} (the paper uses 0.75).")
        base_shape = getattr(base_encoder, "observation_shape", None)
        shape = getattr(encoder, "observation_shape", None)
        if base_shape is not None and shape is not None and tuple(base_shape) != tuple(shape):
            raise ValueError(
                f"the base encoder was built for observations of shape {tuple(base_shape)} but the encoder "
                f"for {tuple(shape)}: train psi on the same env (and image size) as phi."
            )
        if not isinstance(num_actions, int) or num_actions < 1:
            raise ValueError(f"num_actions must be a positive int, got {num_actions!r}.")
        if not callable(action_reduction):
            _check_choice("action_reduction", action_reduction, _REDUCTIONS + ("a callable",))
        _check_choice("pairs", pairs, _PAIRS)
        _check_choice("distance_loss", distance_loss, _DISTANCE_LOSSES)
        _check_choice("transition", transition, _TRANSITIONS)
        _check_choice("base_scale", base_scale, _BASE_SCALES)
        self.convert_to_functional(encoder, "encoder_network", create_target_params=True)
        self.forward_model = forward_model
        if base_encoder is not None:
            base_encoder.requires_grad_(False)
        self.base_encoder = base_encoder
        self.base_distance = base_distance
        self.num_actions = num_actions
        self.gamma = float(gamma)
        self.action_reduction = action_reduction
        self.pairs = pairs
        self.distance_loss = distance_loss
        self.transition = transition
        self.base_scale = base_scale

    # ------------------------------------------------------------------ distances
    def _pairwise(self, a: torch.Tensor, b: torch.Tensor, perm: torch.Tensor | None, p: float = 1.0) -> torch.Tensor:
        """Distances between rows: ``[..., B, B]`` for all pairs (``cdist``: no ``B x B x D``
        tensor), ``[..., B]`` for the permutation pairs ``(i, perm[i])``."""
        if perm is None:
            return torch.cdist(a.float(), b.float(), p=p)
        diff = (a.float() - b[..., perm, :].float()).abs()
        return diff.sum(-1) if p == 1.0 else diff.pow(p).sum(-1).pow(1.0 / p)

    def _base(self, tensordict: TensorDictBase, obs: torch.Tensor, perm: torch.Tensor | None) -> torch.Tensor:
        """C for the batch's pairs: ``[B, B(, A)]`` or, with a permutation, ``[B(, A)]``."""
        if self.base_encoder is not None:
            psi = self.base_encoder(obs)
            return self._pairwise(psi, psi, perm)
        c = self.base_distance(tensordict).float()
        batch = obs.shape[0]
        if c.shape[:2] != (batch, batch) or c.dim() not in (2, 3):
            raise ValueError(
                f"base_distance must return [B, B] or [B, B, num_actions] with B={batch}, got "
                f"{tuple(c.shape)}."
            )
        if perm is not None:
            c = c[torch.arange(batch, device=c.device), perm]
        return c

    def _next_distance(self, z_target: torch.Tensor, perm: torch.Tensor | None) -> torch.Tensor:
        """W between predicted next latents, for every action: ``[A, B, B]`` or ``[A, B]``."""
        batch, dim = z_target.shape
        actions = torch.arange(self.num_actions, device=z_target.device)
        z_rep = z_target.unsqueeze(0).expand(self.num_actions, batch, dim).reshape(-1, dim)
        a_rep = actions.repeat_interleave(batch)
        out = self.forward_model(z_rep, a_rep)
        if self.transition == "deterministic":
            nxt = out.reshape(self.num_actions, batch, dim)
            # Deterministic dynamics: W1 under l1 is the l1 distance of the predictions.
            return self._pairwise(nxt, nxt, perm)
        mean, std = (t.reshape(self.num_actions, batch, dim) for t in out)
        # Closed-form W2 between diagonal Gaussians: sqrt(|mu1 - mu2|^2 + |s1 - s2|^2).
        sq = self._pairwise(mean, mean, perm, p=2.0).pow(2) + self._pairwise(std, std, perm, p=2.0).pow(2)
        return sq.clamp_min(0).sqrt()

    @torch.no_grad()
    def target_distance(
        self, tensordict: TensorDictBase, z_target: torch.Tensor, perm: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``d_hat`` of eq. 4 for the batch's pairs (no gradient)."""
        obs = tensordict.get(self.tensor_keys.observation)
        base = self._base(tensordict, obs, perm)
        if self.base_scale == "batch_mean":
            base = base / base.mean().clamp_min(1e-8)
        nxt = self._next_distance(z_target, perm)  # [A, ...]
        nxt = nxt.movedim(0, -1)  # [..., A]
        if base.dim() == nxt.dim() - 1:
            base = base.unsqueeze(-1)
        per_action = (1.0 - self.gamma) * base + self.gamma * nxt
        return reduce_actions(per_action, self.action_reduction)

    # ------------------------------------------------------------------ loss
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        next_obs = tensordict.get(keys.next_observation)
        action = tensordict.get(keys.action).long()
        batch = obs.shape[0]
        perm = torch.randperm(batch, device=obs.device) if self.pairs == "permutation" else None

        with torch.no_grad(), self.target_encoder_network_params.to_module(self.encoder_network):
            z_target, z_target_next = self.encoder_network(torch.cat((obs, next_obs), 0)).chunk(2, 0)
        target = self.target_distance(tensordict, z_target, perm)

        z = self.encoder_network(obs)
        latent = self._pairwise(z, z, perm)
        if self.distance_loss == "mse":
            loss_metric = F.mse_loss(latent, target)  # eq. 3
        else:
            loss_metric = F.smooth_l1_loss(latent, target)

        # The forward model learns on target latents; no gradient reaches any encoder.
        prediction = self.forward_model(z_target, action)
        if self.transition == "deterministic":
            loss_forward = F.mse_loss(prediction.float(), z_target_next.float())
        else:
            mean, std = prediction
            loss_forward = F.gaussian_nll_loss(mean.float(), z_target_next.float(), std.float().pow(2))

        return TensorDict(
            {
                "loss_metric": loss_metric,
                "loss_forward": loss_forward,
                "target_distance": target.mean().detach(),
                "latent_distance": latent.mean().detach(),
            },
            batch_size=[],
        )
