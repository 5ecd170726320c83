"""The corridor analysis (paper Fig. 4): do representations ignore obstacles the agent can never
reach, and separate partly from fully blocked corridors?"""
from __future__ import annotations

import torch
from torch import nn

from torchrl_simmetric.analysis.attention import encode
from torchrl_simmetric.envs import CorridorLayout, Nav2DEnv
from torchrl_simmetric.envs.grid import render_observation

__all__ = ["corridor_states", "corridor_distances"]


def corridor_states(num_states: int, *, grid_size: int = 20, num_obstacles: int = 15, seed: int = 0):
    """``num_states`` corridor-layout states: obstacles ``[N, H, W]``, agent ``[N, 2]`` and the
    corridor state as :meth:`CorridorLayout.block_distance` (-1 clear, 0 fully blocked, k > 0
    partly blocked k cells ahead)."""
    env = Nav2DEnv(
        grid_size=grid_size, num_obstacles=num_obstacles, min_goal_dist=1, layout="corridor",
        batch_size=(num_states,), seed=seed,
    )
    td = env.reset()
    obstacles = td["observation"][:, 0] > 0
    return obstacles, td["achieved_goal"], CorridorLayout.block_distance(obstacles)


@torch.no_grad()
def corridor_distances(encoder: nn.Module, obstacles: torch.Tensor, agent: torch.Tensor, block: torch.Tensor) -> dict:
    """Mean latent l1 distance caused by (a) unreachable obstacles outside the corridor and
    (b) obstacles that block it.

    (a) pairs of clear-corridor states, which differ only in the outside obstacles;
    (b) each clear state against itself with one obstacle added in the corridor, at every
    distance from the agent (distance 1: fully blocked; further: partly blocked).

    Returns ``{"outside": a, "blocking": b, "ratio": a / b, "blocking_by_distance": [...]}``.
    """
    clear = (block < 0).nonzero().flatten()
    if len(clear) < 2:
        raise ValueError("corridor_distances needs at least 2 clear-corridor states; draw more states.")
    size = obstacles.shape[-1]
    row, first, last = CorridorLayout.geometry(size)
    base_obs = render_observation(obstacles[clear], agent[clear], None)
    z_clear = encode(encoder, base_obs)
    outside = torch.cdist(z_clear, z_clear, p=1)
    outside = outside[~torch.eye(len(clear), dtype=torch.bool)].mean()
    by_distance = []
    for k in range(1, last - first):
        blocked = obstacles[clear].clone()
        blocked[:, row, first + k] = True
        z_blocked = encode(encoder, render_observation(blocked, agent[clear], None))
        by_distance.append(float((z_blocked - z_clear).abs().sum(-1).mean()))
    blocking = sum(by_distance) / len(by_distance)
    return {
        "outside": float(outside),
        "blocking": blocking,
        "ratio": float(outside) / max(blocking, 1e-12),
        "blocking_by_distance": by_distance,
    }
