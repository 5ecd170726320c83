"""How phi starts (``multi_step.init``): as psi scaled to mean distance 1, or new and scaled
to a small mean distance."""

from __future__ import annotations

import torch

from torchrl_simmetric.modules import CoordConvEncoder

__all__ = ["SMALL_START", "init_from_base", "scale_to_mean_distance"]

#: multi_step.init=small: phi's fresh mean l1 distance, in units of the target's mean (~1).
SMALL_START = 0.01


@torch.no_grad()
def init_from_base(phi: CoordConvEncoder, psi: CoordConvEncoder, observation: torch.Tensor) -> float:
    """Start phi as psi scaled so that its mean l1 distance over ``observation`` (a batch) is 1,
    i.e. phi's distances are C / mean(C), the first term of eq. 2 under
    ``base_scale=batch_mean`` (``multi_step.init=psi``); returns the factor. Both encoders must
    have the same architecture."""
    if phi.config != psi.config:
        raise ValueError(
            "multi_step.init=psi copies psi's weights into phi, so both need the same encoder settings; got "
            f"phi {phi.config} and psi {psi.config} (e.g. a single_step.from_run psi built differently): "
            "use multi_step.init=fresh or the same encoder settings."
        )
    phi.load_state_dict(psi.state_dict())
    return scale_to_mean_distance(phi, observation, 1.0)


@torch.no_grad()
def scale_to_mean_distance(encoder: CoordConvEncoder, observation: torch.Tensor, mean: float) -> float:
    """Scale ``encoder``'s latent exactly so that its mean l1 distance over ``observation`` (a
    batch) is ``mean``; returns the factor."""
    z = encoder(observation).float()
    current = torch.cdist(z, z, p=1).mean().item()
    if not current > 0:
        raise ValueError("the encoder's latents do not vary over the batch: there is no distance to scale.")
    encoder.scale_output_(mean / current)
    return mean / current
