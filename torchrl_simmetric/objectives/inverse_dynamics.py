"""The single-step (inverse dynamics) objective, paper eq. 5."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_simmetric.objectives.common import TransitionLoss

__all__ = ["InverseDynamicsLoss"]


class InverseDynamicsLoss(TransitionLoss):
    """Inverse-dynamics loss for the single-step encoder psi (paper eq. 5).

    ``loss_inverse = CE(a, ID(psi(x), psi(x')))``: the cross-entropy of the action that
    caused each transition, predicted from the encoded state and next state. Gradients reach
    the encoder and the inverse model.

    Args:
        encoder: ``observation [B, ...] -> z [B, D]`` (psi).
        inverse_model: ``(z, z_next) -> logits [B, num_actions]`` (ID).

    Keyword Args:
        forward_model: optional latent forward model ``(z, action) -> z_next``; when given,
            ``loss_forward = forward_coef * MSE(P(psi(x), a), psi(x'))`` is added with gradients
            into the encoder too, as in the authors' released code (which used 0.8). The paper
            trains the inverse model alone (the default).
        forward_coef: weight of that term.

    Returns (``forward``):
        a TensorDict with ``"loss_inverse"`` (and ``"loss_forward"`` with a forward model),
        and the detached diagnostic ``"accuracy"`` (share of actions predicted exactly).

    Examples:
        >>> from torchrl_simmetric.modules import CoordConvEncoder, InverseDynamicsHead
        >>> enc = CoordConvEncoder((3, 20, 20))
        >>> loss = InverseDynamicsLoss(enc, InverseDynamicsHead(enc.latent_dim, 4))
        >>> td = TensorDict({"observation": torch.randn(8, 3, 20, 20),
        ...                  "action": torch.randint(4, (8,)),
        ...                  ("next", "observation"): torch.randn(8, 3, 20, 20)}, [8])
        >>> sorted(loss(td).keys())
        ['accuracy', 'loss_inverse']
    """

    def __init__(
        self,
        encoder: nn.Module,
        inverse_model: nn.Module,
        *,
        forward_model: nn.Module | None = None,
        forward_coef: float = 0.8,
    ):
        super().__init__()
        self.encoder = encoder
        self.inverse_model = inverse_model
        self.forward_model = forward_model
        self.forward_coef = float(forward_coef)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        next_obs = tensordict.get(keys.next_observation)
        action = tensordict.get(keys.action).long()
        # One encoder pass over x and x' together (same weights, one batch).
        z, z_next = self.encoder(torch.cat((obs, next_obs), 0)).chunk(2, 0)
        logits = self.inverse_model(z, z_next)
        if action.shape != logits.shape[:-1]:
            raise ValueError(
                f"expected one action index per transition (shape {tuple(logits.shape[:-1])}), got "
                f"{tuple(action.shape)}: store actions as class indices, not one-hot."
            )
        out = {
            # Eq. (5): cross-entropy of the taken action.
            "loss_inverse": F.cross_entropy(logits.float(), action),
            "accuracy": (logits.argmax(-1) == action).float().mean().detach(),
        }
        if self.forward_model is not None:
            predicted = self.forward_model(z, action)
            out["loss_forward"] = self.forward_coef * F.mse_loss(predicted.float(), z_next.float())
        return TensorDict(out, batch_size=[])
