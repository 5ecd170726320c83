"""The single-step (inverse dynamics) objective, paper eq. 5."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec

from torchrl_simmetric.objectives._inputs import action_indices, batch_shape, read, spec_encoding
from torchrl_simmetric.objectives.common import TransitionLoss

__all__ = ["InverseDynamicsLoss"]

# state_dict prefixes before the encoder and inverse model became functional parameters.
_LEGACY_PREFIXES = {"encoder.": "encoder_network_params.", "inverse_model.": "inverse_model_params."}


class InverseDynamicsLoss(TransitionLoss):
    """Inverse-dynamics loss for the single-step encoder psi (paper eq. 5).

    ``loss_inverse = CE(a, ID(psi(x), psi(x')))``: the cross-entropy of the action that
    caused each transition, predicted from the encoded state and next state. Gradients reach
    the encoder and the inverse model.

    The batch may have any leading batch shape ``[*B]`` (its ``batch_size``: a replay buffer's
    ``[B]``, a collector's ``[T, B]``): its ``prod(B)`` transitions are flattened (row-major) into
    one batch, so the loss equals that of ``tensordict.reshape(-1)``.

    Actions: ``"action"`` may be an integer index ``[*B]`` or ``[*B, 1]`` (TorchRL's
    ``Categorical``) or a one-hot ``[*B, A]``, bool or numeric (``OneHot``, e.g. a ``GymEnv``'s
    default). ``action_spec`` states which; without it the shape and dtype decide and a one-hot
    is checked to be one (a host sync per call). Float indices, continuous actions and several
    sub-actions per transition (``MultiCategorical`` / ``MultiOneHot``) are refused with a
    ``ValueError`` saying what to do (a joint action, or ``ActionDiscretizer``).

    The encoder and the inverse model are TorchRL functional networks
    (``convert_to_functional``): their parameters are ``loss.encoder_network_params`` and
    ``loss.inverse_model_params`` (the very ``nn.Parameter`` objects of the modules passed in,
    which training updates in place) and ``loss.get_stateful_net("encoder_network")`` returns a
    copy of psi holding them. ``load_state_dict`` also reads the state dicts this loss wrote
    before (``encoder.*`` / ``inverse_model.*`` keys).

    Args:
        encoder: ``observation [N, ...] -> z [N, D]`` (psi).
        inverse_model: ``(z, z_next) -> logits [N, num_actions]`` (ID).

    Keyword Args:
        forward_model: optional latent forward model ``(z, action int64 [N]) -> z_next``; when given,
            ``loss_forward = forward_coef * MSE(P(psi(x), a), psi(x'))`` is added with gradients
            into the encoder too, as in the authors' released code (which used 0.8). The paper
            trains the inverse model alone (the default). A plain submodule
            (``loss.forward_model``), as in :class:`RecursiveMetricLoss`.
        forward_coef: weight of that term.
        action_spec: the env's action spec (TorchRL ``Categorical`` or ``OneHot``, or a
            ``Composite`` holding ``"action"``); optional, see Actions above. Its number of
            actions must match the inverse model's logits.

    Returns (``forward``):
        a TensorDict with ``"loss_inverse"`` (and ``"loss_forward"`` with a forward model),
        and the detached diagnostic ``"accuracy"`` (share of actions predicted exactly); the
        keys are :attr:`out_keys`. A missing input raises a ``KeyError`` naming the key and the
        ``set_keys(...)`` that points the loss elsewhere.

    Examples:
        >>> from torchrl_simmetric.modules import CoordConvEncoder, InverseDynamicsHead
        >>> enc = CoordConvEncoder((3, 20, 20))
        >>> loss = InverseDynamicsLoss(enc, InverseDynamicsHead(enc.latent_dim, 4))
        >>> td = TensorDict({"observation": torch.randn(8, 3, 20, 20),
        ...                  "action": torch.randint(4, (8,)),
        ...                  ("next", "observation"): torch.randn(8, 3, 20, 20)}, [8])
        >>> sorted(loss(td).keys())
        ['accuracy', 'loss_inverse']
        >>> one_hot = td.set("action", torch.nn.functional.one_hot(td["action"], 4).bool())
        >>> sorted(loss(one_hot).keys()) == sorted(loss.out_keys)
        True
    """

    encoder_network: nn.Module
    encoder_network_params: TensorDictParams
    target_encoder_network_params: TensorDictParams
    inverse_model: nn.Module
    inverse_model_params: TensorDictParams
    target_inverse_model_params: TensorDictParams

    def __init__(
        self,
        encoder: nn.Module,
        inverse_model: nn.Module,
        *,
        forward_model: nn.Module | None = None,
        forward_coef: float = 0.8,
        action_spec: TensorSpec | None = None,
    ):
        super().__init__()
        self.action_encoding, self.num_actions = spec_encoding(action_spec) if action_spec is not None else (None, None)
        # Registered in this order so that loss.parameters() keeps the order of the
        # plain-submodule layout (encoder, inverse model, forward model): old optimiser
        # checkpoints still line up.
        self.convert_to_functional(encoder, "encoder_network")
        self.convert_to_functional(inverse_model, "inverse_model")
        self.forward_model = forward_model
        self.forward_coef = float(forward_coef)

    # The functional parameters leave the inverse model itself out of ``state_dict``: its extra
    # state (``InverseDynamicsHead`` records what its MLP reads) is kept here instead.
    def _inverse_model_has_extra_state(self) -> bool:
        return type(self.inverse_model).get_extra_state is not nn.Module.get_extra_state

    def get_extra_state(self) -> dict:
        return {"inverse_model": self.inverse_model.get_extra_state()} if self._inverse_model_has_extra_state() else {}

    def set_extra_state(self, state: dict) -> None:
        if "inverse_model" in state and self._inverse_model_has_extra_state():
            self.inverse_model.set_extra_state(state["inverse_model"])

    def _default_out_keys(self) -> list[NestedKey]:
        return ["loss_inverse"] + (["loss_forward"] if self.forward_model is not None else []) + ["accuracy"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = read(tensordict, keys.observation, field="observation", why="the states x")
        next_obs = read(tensordict, keys.next_observation, field="next_observation", why="the next states x'")
        action = read(tensordict, keys.action, field="action", why="the action of each transition")
        shape = batch_shape(tensordict, obs)
        n, dims = shape.numel(), len(shape)
        if n == 0:
            raise ValueError("InverseDynamicsLoss got an empty batch (0 transitions): sample at least one transition.")
        # Leading batch dims flattened: one row per transition, the class dim last.
        obs, next_obs = obs.reshape(n, *obs.shape[dims:]), next_obs.reshape(n, *next_obs.shape[dims:])
        # One encoder pass over x and x' together (same weights, one batch).
        z, z_next = self.encoder_network(torch.cat((obs, next_obs), 0)).chunk(2, 0)
        logits = self.inverse_model(z, z_next)
        num_actions = logits.shape[-1]
        if self.num_actions is not None and self.num_actions != num_actions:
            raise ValueError(
                f"action_spec has {self.num_actions} actions but the inverse model gives {num_actions} logits: "
                "build the inverse model for the env's action space."
            )
        action = action_indices(
            action, batch_shape=shape, key=keys.action, encoding=self.action_encoding, num_actions=num_actions
        ).reshape(n)
        out = {
            # Eq. (5): cross-entropy of the taken action.
            "loss_inverse": F.cross_entropy(logits.float(), action),
            "accuracy": (logits.argmax(-1) == action).float().mean().detach(),
        }
        if self.forward_model is not None:
            predicted = self.forward_model(z, action)
            out["loss_forward"] = self.forward_coef * F.mse_loss(predicted.float(), z_next.float())
        return TensorDict(out, batch_size=[])

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        """Read state dicts of the plain-submodule layout too (``encoder.*``, ``inverse_model.*``),
        and those without the inverse model's extra state."""
        legacy = [k for k in state_dict if any(k.startswith(prefix + old) for old in _LEGACY_PREFIXES)]
        for key in legacy:
            old, new = next((o, n) for o, n in _LEGACY_PREFIXES.items() if key.startswith(prefix + o))
            state_dict[prefix + new + key[len(prefix + old) :]] = state_dict.pop(key)
        if legacy:
            # That layout did not save non-persistent buffers (e.g. CoordConv's coordinate
            # channels); the functional parameters hold them: they keep their values.
            for name in ("encoder_network", "inverse_model"):
                module = getattr(self, name)
                transient = {
                    f"{sub_name}.{b}" if sub_name else b
                    for sub_name, sub in module.named_modules()
                    for b in sub._non_persistent_buffers_set
                }
                for key, value in getattr(self, name + "_params").state_dict(prefix=f"{prefix}{name}_params.").items():
                    if key[len(f"{prefix}{name}_params.") :] in transient:
                        state_dict.setdefault(key, value)
        if f"{prefix}_extra_state" not in state_dict:
            # written before this loss kept its inverse model's record: nothing to check for a model
            # without one; InverseDynamicsHead assumes its own inputs, with a warning
            unrecorded = getattr(self.inverse_model, "unrecorded_inputs", None)
            state_dict[f"{prefix}_extra_state"] = {"inverse_model": unrecorded()} if unrecorded else {}
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
