"""A fully connected encoder for vector observations (CartPole, proprioceptive states, ...)."""

from __future__ import annotations

import operator
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["MLPEncoder"]


class MLPEncoder(nn.Module):
    """MLP encoder: ``observation [*B, in_features] -> latent [*B, latent_dim]``.

    The vector-observation counterpart of :class:`~torchrl_simmetric.modules.CoordConvEncoder`,
    usable as psi (with :class:`~torchrl_simmetric.objectives.InverseDynamicsLoss`), as phi
    (with :class:`~torchrl_simmetric.objectives.RecursiveMetricLoss`) and as the encoder of a
    Q-network (:func:`~torchrl_simmetric.dqn.make_q_actor`). ``len(hidden)`` Linear + ReLU
    layers, then a linear output layer. There is no ReLU on the latent, so no latent dimension
    is dead: with one there, 2-8 % of a fresh encoder's 64 latent dims were 0 on every CartPole
    state and ~20 % on more than 90 % of them (8 seeds). Latents may be negative, which the l1
    distances of the metric do not mind.

    Weights are He-normal for ReLU stacks (fan-in) and biases zero, as
    ``CoordConvEncoder(init="kaiming")``: activations keep their scale through the layers, so a
    fresh encoder's latents vary about as much as its inputs (on CartPole states from a random
    policy, whose four dims vary with std 0.09-0.8: latent dims with std 0.09-1.2, median
    0.33-0.41 over 8 seeds, none constant). With zero biases the fresh encoder
    is positively homogeneous, ``f(c x) = c f(x)`` for ``c > 0``: inputs far from unit scale
    give latents far from it too (standardise such observations, e.g. with TorchRL's
    ``ObservationNorm``).

    Args:
        in_features: size of the observation vector, from the env's observation spec
            (``env.observation_spec["observation"].shape[-1]``).

    Keyword Args:
        latent_dim: size of the latent. 64 by default: far more than a low-dimensional state
            needs to be told apart, and small enough that the ``B x B`` l1 distances of
            :class:`~torchrl_simmetric.objectives.RecursiveMetricLoss` stay cheap.
        hidden: widths of the hidden layers. ``(256, 256)`` by default: the paper's heads use
            one hidden layer of 256 ReLU units (appendix A.2); the encoder, which has to shape
            the metric itself, gets two (~84k parameters for a 4-dim state; a training step
            at batch 128 takes a few milliseconds on one CPU thread).

    Examples:
        >>> enc = MLPEncoder(4)
        >>> enc(torch.zeros(8, 4)).shape
        torch.Size([8, 64])
        >>> enc(torch.zeros(5, 8, 4)).shape  # a collector's [T, B]
        torch.Size([5, 8, 64])
        >>> MLPEncoder(**enc.config).config == enc.config
        True
    """

    def __init__(self, in_features: int, *, latent_dim: int = 64, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        try:  # ints, numpy ints, a torch.Size entry; not floats, bools or shapes
            size = operator.index(in_features) if not isinstance(in_features, bool) else 0
        except TypeError:
            size = 0
        if size < 1:
            raise ValueError(
                f"in_features must be a positive int (the observation vector's size), got {in_features!r}: "
                'e.g. env.observation_spec["observation"].shape[-1].'
            )
        in_features = size
        if int(latent_dim) < 1 or any(int(h) < 1 for h in hidden):
            raise ValueError(f"latent_dim and the hidden widths must be >= 1, got {latent_dim} and {list(hidden)}.")
        self._config = {"in_features": in_features, "latent_dim": int(latent_dim), "hidden": [int(h) for h in hidden]}
        self.in_features = in_features
        # As CoordConvEncoder's: RecursiveMetricLoss checks that psi and phi take the same observations.
        self.observation_shape = (in_features,)
        self.latent_dim = int(latent_dim)
        layers: list[nn.Module] = []
        width = self.in_features
        for out in self._config["hidden"]:
            layers += [nn.Linear(width, out), nn.ReLU()]
            width = out
        layers.append(nn.Linear(width, self.latent_dim))  # linear output: no dead latent dims
        self.net = nn.Sequential(*layers)
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                nn.init.kaiming_normal_(layer.weight, mode="fan_in", nonlinearity="relu")
                nn.init.zeros_(layer.bias)

    @property
    def config(self) -> dict:
        """Constructor arguments that rebuild this encoder: ``MLPEncoder(**encoder.config)``."""
        return {**self._config, "hidden": list(self._config["hidden"])}

    @torch.no_grad()
    def scale_output_(self, factor: float) -> None:
        """Multiply the latent by ``factor > 0`` exactly, in place: the output layer's weight and
        bias are scaled. That layer is linear (no ReLU after it), so ``W x + b`` becomes
        ``factor * (W x + b)`` whatever the sign of the entries, and distances between latents
        keep their ratios. (A negative factor would be exact too, but flips the latent; it is
        refused, as by :meth:`CoordConvEncoder.scale_output_`, whose ReLU output commutes with
        positive scales only.)"""
        if not factor > 0:
            raise ValueError(f"the scale factor must be > 0, got {factor}.")
        last = self.net[-1]
        last.weight.mul_(factor)
        last.bias.mul_(factor)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.dim() < 1 or observation.shape[-1] != self.in_features:
            raise ValueError(
                f"the encoder was built for observations of shape {self.observation_shape}, got "
                f"{tuple(observation.shape[-1:])} (observation of shape {tuple(observation.shape)}): rebuild it "
                "from this env's observation spec."
            )
        if observation.dtype not in (torch.float32, torch.bfloat16, torch.float16):
            fix = (
                "convert them with .float(), or add torchrl.envs.DoubleToFloat() to the env"
                if observation.dtype == torch.float64
                else "convert them with .float()"
            )
            raise TypeError(f"the encoder takes float32 observations, got {observation.dtype}: {fix}.")
        return self.net(observation)
