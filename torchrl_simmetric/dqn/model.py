"""The Q-network: an encoder and a one-hidden-layer head, as a TorchRL ``QValueActor``; and the
one-factor rescaling of a pretrained encoder's latents (``latent_scale=unit``)."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.data import Binary, Categorical, MultiCategorical, MultiOneHot, OneHot
from torchrl.envs import EnvBase
from torchrl.modules import QValueActor

from torchrl_simmetric.modules import mlp
from torchrl_simmetric.modules.io import latent_spread
from torchrl_simmetric.precision import autocast_context, resolve_autocast

__all__ = ["QNetwork", "make_q_actor", "rescale_latent"]


class QNetwork(nn.Module):
    """``observation -> Q values [*B, num_actions]``: an encoder and a head with one hidden
    layer of 256 ReLU units (the released code's DQN head).

    The head's input size is ``latent_dim``, by default the encoder's ``latent_dim``
    attribute. With several inputs (``make_q_actor(..., in_keys=[...])``) the encoder is called
    on all of them, in that order.

    ``autocast="bf16"`` runs the encoder (nearly all of the compute) under bf16 autocast; the
    head stays in float32 so that close action values are still told apart. ``"auto"``
    chooses bf16 or float32 for the device of the observations
    (:func:`~torchrl_simmetric.precision.resolve_autocast`, once per device type).
    """

    def __init__(
        self,
        encoder: nn.Module,
        num_actions: int,
        hidden: int = 256,
        autocast: str | None = None,
        *,
        latent_dim: int | None = None,
    ):
        super().__init__()
        resolve_autocast(autocast, "cpu")  # an unknown name fails here
        self.encoder = encoder
        self.head = mlp(encoder.latent_dim if latent_dim is None else int(latent_dim), num_actions, hidden)
        self.autocast = autocast
        self._resolved: dict[str, str] = {}  # "auto" resolved per device type

    def _autocast_for(self, device: torch.device) -> str | None:
        if self.autocast != "auto":
            return self.autocast
        if device.type not in self._resolved:
            self._resolved[device.type] = resolve_autocast("auto", device)[0]
        return self._resolved[device.type]

    def forward(self, observation: torch.Tensor, *others: torch.Tensor) -> torch.Tensor:
        with autocast_context(observation.device, self._autocast_for(observation.device)):
            latent = self.encoder(observation, *others)
        return self.head(latent.float())


def make_q_actor(
    env: EnvBase, encoder: nn.Module, hidden: int = 256, autocast: str | None = None, *, in_keys=None
) -> QValueActor:
    """A TorchRL :class:`~torchrl.modules.QValueActor` (greedy action, action values) on
    ``encoder``, for any TorchRL env with one discrete action.

    The number of actions and the action encoding come from the env's action spec
    (``env.action_spec_unbatched``): a ``Categorical`` spec gives int64 index actions (this
    project's envs), a ``OneHot`` spec one-hot actions (a ``GymEnv``'s default), so the actor's
    ``spec`` is the env's and its actions can be stepped as they are. The action is written
    under ``env.action_key``.

    Args:
        env: a TorchRL env (``EnvBase``) with a ``Categorical`` or ``OneHot`` action spec.
        encoder: ``observation [*B, ...] -> latent [*B, D]``; ``D`` is its ``latent_dim``
            attribute, or, without one, found by calling it once on the zero observation of
            ``env.observation_spec``.
        hidden: width of the Q head's hidden layer.
        autocast: the encoder's precision (see :class:`QNetwork`).

    Keyword Args:
        in_keys: the observation entries the encoder reads (default ``["observation"]``);
            with several, the encoder is called on all of them, in that order.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_simmetric.modules import MLPEncoder
        >>> env = GymEnv("CartPole-v1")
        >>> actor = make_q_actor(env, MLPEncoder(4))
        >>> bool(env.action_spec.is_in(actor(env.reset())["action"]))  # one-hot, as a GymEnv's spec
        True
    """
    in_keys = ["observation"] if in_keys is None else list(in_keys)
    if not in_keys:
        raise ValueError("in_keys must name at least one observation entry, e.g. ['observation'].")
    spec = env.action_spec_unbatched
    if isinstance(spec, (MultiCategorical, MultiOneHot, Binary)) or not isinstance(spec, (Categorical, OneHot)):
        raise ValueError(
            f"make_q_actor needs an env with one discrete action (a Categorical or OneHot action spec), got a "
            f"{type(spec).__name__} of shape {list(spec.shape)}: discretise a continuous action with "
            "torchrl.envs.transforms.ActionDiscretizer, or combine several sub-actions into one joint action."
        )
    latent_dim = getattr(encoder, "latent_dim", None)
    if latent_dim is None:  # probe the encoder once on the spec's zero observation
        observation_spec = env.observation_spec_unbatched
        missing = [key for key in in_keys if key not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"the env's observation spec has no {missing}: pass in_keys= its observation entries.")
        training = encoder.training
        encoder.eval()
        with torch.no_grad():
            latent_dim = int(encoder(*(observation_spec[key].zero().unsqueeze(0) for key in in_keys)).shape[-1])
        encoder.train(training)
    return QValueActor(
        QNetwork(encoder, int(spec.space.n), hidden, autocast=autocast, latent_dim=latent_dim),
        in_keys=in_keys,
        spec=spec,
        action_key=env.action_key,
    )


@torch.no_grad()
def rescale_latent(encoder: nn.Module, observation: torch.Tensor, target_std: float = 1.0) -> float:
    """Scale a CoordConv encoder's output by one positive factor so that its latents vary
    across ``observation`` (a batch) with a mean per-dimension standard deviation of
    ``target_std``; returns the factor.

    The encoder's ``scale_output_`` multiplies its last layer's weight and bias by the factor
    (for the CoordConv encoder ReLU and max pooling commute with a positive scale), so the
    latent is exactly ``factor * encoder(x)``: distances
    between latents keep their ratios (a metric encoder stays the same metric, up to scale),
    only their size changes. A pretrained encoder whose latents barely vary (phi trained with
    ``base_scale=batch_mean`` has mean pairwise distances ~0.5 summed over 196 dimensions)
    otherwise hands the fresh Q head inputs that look constant.
    """
    if not hasattr(encoder, "scale_output_"):
        raise ValueError(
            "rescale_latent needs an encoder with an exact scale_output_ (CoordConvEncoder, MLPEncoder), got "
            f"{type(encoder).__name__}."
        )
    spread = latent_spread(encoder, observation)
    if not spread > 0:
        raise ValueError("the encoder's latents do not vary over these observations: nothing to rescale.")
    factor = float(target_std) / spread
    encoder.scale_output_(factor)
    return factor
