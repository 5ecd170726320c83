"""Fully connected heads on latents (paper appendix A.2: one hidden layer of 256 ReLU units)."""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["HEAD_INPUTS", "mlp", "InverseDynamicsHead", "ForwardModel", "GaussianForwardModel", "PixelDecoder"]


def mlp(in_dim: int, out_dim: int, hidden: int = 256) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))


#: What the inverse model's MLP reads (``InverseDynamicsHead(inputs=)``).
HEAD_INPUTS = ("pair", "difference")


class InverseDynamicsHead(nn.Module):
    """``ID(z, z_next) -> logits [B, num_actions]`` (paper eq. 5).

    ``inputs="pair"`` (the paper) feeds ``[z, z_next]`` to the MLP; ``"difference"`` feeds
    ``[z, z_next - z]``. Both are the same family of functions (an invertible linear map of the
    input, which the first layer absorbs), parametrised differently: with ``"pair"`` a feature
    of the move needs two weight blocks that cancel the states' common part, ``z``, whose
    differences between states are ~5x the move's change in a fresh Nav2D encoder; with
    ``"difference"`` it is one block (docs/pretraining.md, "psi's plateau").

    Examples:
        >>> head = InverseDynamicsHead(8, 4, inputs="difference")
        >>> head(torch.zeros(2, 8), torch.ones(2, 8)).shape
        torch.Size([2, 4])
    """

    def __init__(self, latent_dim: int, num_actions: int, hidden: int = 256, *, inputs: str = "pair"):
        super().__init__()
        if inputs not in HEAD_INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(HEAD_INPUTS)}, got {inputs!r}.")
        self.num_actions = num_actions
        self.inputs = inputs
        self.net = mlp(2 * latent_dim, num_actions, hidden)

    def forward(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        second = z_next if self.inputs == "pair" else z_next - z
        return self.net(torch.cat((z, second), -1))

    # Both parametrisations have the same weight shapes, so a state dict records which one it
    # holds: loading one into the other would run without error and mean something else.
    def get_extra_state(self) -> dict:
        return {"inputs": self.inputs}

    def set_extra_state(self, state: dict) -> None:
        saved = state.get("inputs") if isinstance(state, dict) else None
        if saved != self.inputs:
            raise ValueError(
                f"this state dict is of an inverse model that reads inputs={saved!r}, but this head "
                f"reads inputs={self.inputs!r}: build the head with inputs={saved!r} (pretraining: "
                f"single_step.head_inputs={saved}), or start the stage afresh (resume=false)."
            )

    def unrecorded_inputs(self) -> dict:
        """The extra state to assume for a state dict written before the head recorded its
        inputs (with a warning: that state dict may be of the other parametrisation)."""
        warnings.warn(
            "this inverse model's state dict does not record what its MLP reads (written before "
            f"the head kept it); loaded as inputs={self.inputs!r}. Checkpoints that predate the record "
            "were all inputs='pair' (pretraining: single_step.head_inputs=pair).",
            stacklevel=3,
        )
        return self.get_extra_state()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = f"{prefix}_extra_state"
        if key not in state_dict and f"{prefix}net.0.weight" in state_dict:
            state_dict[key] = self.unrecorded_inputs()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


class ForwardModel(nn.Module):
    """Deterministic latent forward model ``P(z, action) -> z_next`` (paper Sec. 4.2)."""

    def __init__(self, latent_dim: int, num_actions: int, hidden: int = 256):
        super().__init__()
        self.num_actions = num_actions
        self.net = mlp(latent_dim + num_actions, latent_dim, hidden)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        one_hot = F.one_hot(action.long(), self.num_actions).to(z.dtype)
        return self.net(torch.cat((z, one_hot), -1))


class GaussianForwardModel(nn.Module):
    """Diagonal-Gaussian latent forward model: ``P(z, action) -> (mean, std)``, for stochastic
    dynamics (the paper's Sec. 4.2 suggestion, after Zhang et al.'s DBC)."""

    def __init__(self, latent_dim: int, num_actions: int, hidden: int = 256, min_std: float = 1e-3):
        super().__init__()
        self.num_actions = num_actions
        self.min_std = min_std
        self.net = mlp(latent_dim + num_actions, 2 * latent_dim, hidden)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        one_hot = F.one_hot(action.long(), self.num_actions).to(z.dtype)
        mean, raw_std = self.net(torch.cat((z, one_hot), -1)).chunk(2, -1)
        return mean, F.softplus(raw_std) + self.min_std


class PixelDecoder(nn.Module):
    """``z [B, D] -> observation [B, *observation_shape]``: the decoder of the reconstruction
    baseline (an MLP with one hidden layer, like the other heads; a 10 x 10 Nav2D image with 4
    channels is 400 numbers).

    Examples:
        >>> PixelDecoder(8, (4, 10, 10))(torch.zeros(2, 8)).shape
        torch.Size([2, 4, 10, 10])
    """

    def __init__(self, latent_dim: int, observation_shape, hidden: int = 256):
        super().__init__()
        self.observation_shape = tuple(int(d) for d in observation_shape)
        self.net = mlp(latent_dim, math.prod(self.observation_shape), hidden)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).view(*z.shape[:-1], *self.observation_shape)
