"""The reconstruction baseline: an autoencoder objective, which must encode every pixel,
including what the agent cannot affect (the paper's argument for controllability, Sec. 1)."""

from __future__ import annotations

from dataclasses import dataclass

import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_simmetric.objectives._inputs import key_str, no_value_estimator, read

__all__ = ["ReconstructionLoss"]


class ReconstructionLoss(LossModule):
    """Pixel MSE of an autoencoder: ``loss_reconstruction = mean (decoder(encoder(x)) - x)^2``.

    The encoder is the one being compared (the same architecture as psi and phi); the decoder
    (e.g. :class:`~torchrl_simmetric.modules.PixelDecoder`) maps its latents back to the
    observation's shape. The batch may have any leading dims; only ``"observation"`` is read
    (``set_keys(observation=...)`` points elsewhere), pixel or vector alike. Optimise
    ``loss.parameters()`` (encoder and decoder).

    Examples:
        >>> import torch
        >>> from torchrl_simmetric.modules import PixelDecoder
        >>> loss = ReconstructionLoss(nn.Linear(12, 4), PixelDecoder(4, (12,)))
        >>> out = loss(TensorDict({"observation": torch.randn(3, 5, 12)}, [3, 5]))
        >>> list(out.keys())
        ['loss_reconstruction']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with :meth:`set_keys`."""

        observation: NestedKey = "observation"

    default_keys = _AcceptedKeys

    def __init__(self, encoder: nn.Module, decoder: nn.Module):
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder

    @property
    def in_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.observation]

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_reconstruction"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """No value estimator: nothing to forward the keys to."""

    def make_value_estimator(self, value_type=None, **hyperparams):
        raise no_value_estimator(self)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.tensor_keys.observation
        obs = read(tensordict, key, field="observation", why="the observations to reconstruct")
        batch_dims = tensordict.batch_dims
        flat = obs.reshape(-1, *obs.shape[batch_dims:]) if batch_dims != 1 else obs
        if flat.shape[0] == 0:
            raise ValueError(f"ReconstructionLoss got an empty batch ({key_str(key)} {tuple(obs.shape)}).")
        recon = self.decoder(self.encoder(flat))
        if recon.shape != flat.shape:
            raise ValueError(
                f"the decoder returned {tuple(recon.shape[1:])} per sample but {key_str(key)} is "
                f"{tuple(flat.shape[1:])}: build it for the observation's shape (PixelDecoder(latent_dim, shape))."
            )
        return TensorDict({"loss_reconstruction": F.mse_loss(recon.float(), flat.float())}, batch_size=[])
