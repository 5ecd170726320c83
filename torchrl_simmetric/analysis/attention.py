"""Obstacle attention (paper Fig. 3): how much a representation changes when an obstacle is
placed at each cell."""

from __future__ import annotations

import torch
from torch import nn

from torchrl_simmetric.envs.grid import l1_distance_map, render_observation
from torchrl_simmetric.modules.io import latent_spread

__all__ = ["encode", "latent_spread", "obstacle_attention", "distractor_attention", "attention_by_distance"]


@torch.no_grad()
def encode(
    encoder: nn.Module, observations: torch.Tensor, *, batch_size: int = 2048, autocast: bool = True
) -> torch.Tensor:
    """Latents of ``observations`` in chunks, in float32 (bf16 autocast on the way).

    Nav2D states that the analysis renders have the paper's 3 channels; an encoder of an env
    with distractors (4 input channels) sees them with an empty distractor channel (all -1),
    so that its yardstick, attention and corridor figures measure the agent's world alone
    (the invariance score measures the distractors' share)."""
    device = next(encoder.parameters()).device
    shape = getattr(encoder, "observation_shape", None)
    if shape is not None and observations.dim() == 4 and observations.shape[1] == 3 and tuple(shape)[0] == 4:
        empty = torch.full_like(observations[:, :1], -1.0)
        observations = torch.cat([observations, empty], 1)
    out = []
    for chunk in observations.split(batch_size):
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
            out.append(encoder(chunk.to(device)).float())
    return torch.cat(out)


@torch.no_grad()
def obstacle_attention(
    encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    goal: torch.Tensor | None = None,
    *,
    batch_size: int = 2048,
    autocast: bool = True,
) -> torch.Tensor:
    """Obstacle attention of ``encoder`` in Nav2D states.

    For each state and each free cell c (not the agent, not the goal, not already an
    obstacle): the l1 distance between the representation of the state and that of the same
    state with an obstacle added at c. The states are rendered as the encoders were trained,
    with the goal channel masked.

    Args:
        encoder: ``observation [B, 3, H, W] -> z [B, D]``.
        obstacles: bool ``[N, H, W]``.
        agent: int64 ``[N, 2]``.
        goal: optional int64 ``[N, 2]``, only excluded from the map.

    Returns:
        float32 ``[N, H, W]``, NaN at the excluded cells.
    """
    n, height, width = obstacles.shape
    cells = height * width
    attention = _cell_attention(encoder, render_observation(obstacles, agent, None), 0, batch_size, autocast)
    excluded = obstacles.reshape(n, cells).clone().cpu()
    rows = torch.arange(n)
    excluded[rows, (agent[:, 0] * width + agent[:, 1]).cpu()] = True
    if goal is not None:
        excluded[rows, (goal[:, 0] * width + goal[:, 1]).cpu()] = True
    return attention.masked_fill(excluded, float("nan")).reshape(n, height, width)


def _cell_attention(encoder, base: torch.Tensor, channel: int, batch_size: int, autocast: bool) -> torch.Tensor:
    """``[N, H * W]``: the l1 change of the latent of each state of ``base`` when ``channel``
    is switched on at each cell in turn."""
    n, channels, height, width = base.shape
    cells = height * width
    z0 = encode(encoder, base, batch_size=batch_size, autocast=autocast)
    attention = torch.empty(n, cells)
    for i in range(n):
        variants = base[i].expand(cells, channels, height, width).clone()
        variants[:, channel].view(cells, cells).fill_diagonal_(1.0)  # variant c: the channel on at cell c
        z = encode(encoder, variants, batch_size=batch_size, autocast=autocast)
        attention[i] = (z - z0[i]).abs().sum(-1).cpu()
    return attention


@torch.no_grad()
def distractor_attention(
    encoder: nn.Module, obstacles: torch.Tensor, agent: torch.Tensor, *, batch_size: int = 2048, autocast: bool = True
) -> torch.Tensor:
    """Fig. 3 for the distractor channel: for each state (rendered with no distractor) and each
    cell c, the l1 change of the latent when one distractor is placed at c. Distractors pass
    over everything, so no cell is excluded. ``encoder`` reads 4-channel observations.

    Returns:
        float32 ``[N, H, W]``.
    """
    n, height, width = obstacles.shape
    base = render_observation(obstacles, agent, None, torch.zeros(n, 0, 2, dtype=torch.int64))
    return _cell_attention(encoder, base, 3, batch_size, autocast).reshape(n, height, width)


def attention_by_distance(
    attention: torch.Tensor, agent: torch.Tensor, max_distance: int | None = None
) -> torch.Tensor:
    """Mean attention over states and cells at each L1 distance ``d`` from the agent:
    ``[max_distance + 1]`` (NaN where no cell lies at that distance; index 0 is the agent)."""
    n, height, width = attention.shape
    dist = l1_distance_map(agent.cpu(), height, width)
    max_distance = int(dist.max()) if max_distance is None else max_distance
    out = torch.full((max_distance + 1,), float("nan"))
    for d in range(max_distance + 1):
        values = attention[(dist == d) & ~attention.isnan()]
        if len(values):
            out[d] = values.mean()
    return out
