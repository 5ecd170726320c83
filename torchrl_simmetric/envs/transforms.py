"""TorchRL transforms for envs this project did not write."""

from __future__ import annotations

import torch
from torchrl.data import Categorical, MultiCategorical
from torchrl.envs import Transform

__all__ = ["JointAction"]


class JointAction(Transform):
    """One ``Categorical`` action for several discrete sub-actions.

    ``ActionDiscretizer`` maps a ``[D]`` continuous action to ``MultiCategorical(nvec)``, one
    index per dim (its ``categorical=True`` means an index per dim rather than one-hot, not one
    joint index). The losses take one action per transition, so this transform, appended after
    it, exposes ``Categorical(prod(nvec))`` and writes the per-dim indices back on the way to
    the env: joint index ``a = a_0 * n_1 + a_1`` (mixed radix, last dim fastest).

    Examples:
        >>> from torchrl.envs import ActionDiscretizer, GymEnv, TransformedEnv
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), ActionDiscretizer(5))
        >>> _ = env.append_transform(JointAction())
        >>> env.full_action_spec["action"].n
        5
    """

    def __init__(self, action_key="action"):
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])

    def transform_input_spec(self, input_spec):
        key = self.in_keys_inv[0]
        spec = input_spec["full_action_spec", key]
        if not isinstance(spec, MultiCategorical):
            raise TypeError(
                f"JointAction needs a MultiCategorical action (ActionDiscretizer's), got {type(spec).__name__}."
            )
        nvec = torch.as_tensor(spec.nvec).reshape(-1, spec.shape[-1])[0]  # same values in every batch entry
        # radix[i] = n_{i+1} * ... * n_{D-1}: a_i = (a // radix[i]) % n_i
        radix = torch.cat((nvec.flip(0).cumprod(0).flip(0)[1:], nvec.new_ones(1)))
        self.register_buffer("nvec", nvec)
        self.register_buffer("radix", radix)
        input_spec["full_action_spec", key] = Categorical(int(nvec.prod()), shape=spec.shape[:-1], device=spec.device)
        return input_spec

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        return (action.unsqueeze(-1) // self.radix) % self.nvec
