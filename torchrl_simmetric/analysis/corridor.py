"""The corridor analysis (paper Fig. 4): do representations ignore obstacles the agent can never
reach, and separate partly from fully blocked corridors?"""

from __future__ import annotations

import torch
from torch import nn

from torchrl_simmetric.analysis.attention import encode, obstacle_attention
from torchrl_simmetric.analysis.exact_metric import exact_obstacle_attention
from torchrl_simmetric.envs import CorridorLayout, Nav2DEnv
from torchrl_simmetric.envs.grid import render_observation

__all__ = ["MAX_CLEAR_STATES", "corridor_distances", "corridor_states", "corridor_structure", "exact_corridor_ratio"]

#: Clear-corridor states :func:`corridor_distances` takes at most (Fig. 4's ratio).
MAX_CLEAR_STATES = 48


def corridor_states(num_states: int, *, grid_size: int = 20, num_obstacles: int = 15, seed: int = 0):
    """``num_states`` corridor-layout states: obstacles ``[N, H, W]``, agent ``[N, 2]`` and the
    corridor state as :meth:`CorridorLayout.block_distance` (-1 clear, 0 fully blocked, k > 0
    partly blocked k cells ahead)."""
    env = Nav2DEnv(
        grid_size=grid_size,
        num_obstacles=num_obstacles,
        min_goal_dist=1,
        layout="corridor",
        batch_size=(num_states,),
        seed=seed,
    )
    td = env.reset()
    obstacles = td["observation"][:, 0] > 0
    return obstacles, td["achieved_goal"], CorridorLayout.block_distance(obstacles)


def corridor_structure(size: int) -> torch.Tensor:
    """bool ``[size, size]``: the corridor's cells and its walls; everything else is outside."""
    row, first, last = CorridorLayout.geometry(size)
    structure = torch.zeros(size, size, dtype=torch.bool)
    structure[row - 1 : row + 2, first - 1 : last + 2] = True
    return structure


@torch.no_grad()
def exact_corridor_ratio(
    base_encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    block: torch.Tensor,
    *,
    max_states: int = 4,
    cells: int = 4,
    gamma: float = 0.75,
    action_reduction: str = "mean",
    seed: int = 0,
) -> dict:
    """The outside / blocking ratio of :func:`corridor_distances` for the exact metric of eq. 2
    built on ``base_encoder`` (:func:`~torchrl_simmetric.analysis.exact_obstacle_attention`), in
    up to ``max_states`` clear-corridor states, ``cells`` random outside cells and ``cells``
    random corridor cells each: what a phi trained to convergence would show."""
    clear = (block < 0).nonzero().flatten()[:max_states]
    size = obstacles.shape[-1]
    row, first, last = CorridorLayout.geometry(size)
    structure = corridor_structure(size)
    gen = torch.Generator().manual_seed(seed)
    outside, inside = [], []
    for i in clear.tolist():
        free_outside = ((~structure) & ~obstacles[i]).nonzero()
        corridor = torch.stack((torch.full((last - first,), row), torch.arange(first + 1, last + 1)), -1)
        for pool, out in ((free_outside, outside), (corridor, inside)):
            pick = pool[torch.randperm(len(pool), generator=gen)[:cells]]
            out += exact_obstacle_attention(
                base_encoder, obstacles[i], agent[i], pick, gamma=gamma, action_reduction=action_reduction
            ).tolist()
    outside_mean, blocking = sum(outside) / len(outside), sum(inside) / len(inside)
    return {
        "outside": outside_mean,
        "blocking": blocking,
        "ratio": outside_mean / max(blocking, 1e-12),
        "num_states": len(clear),
        "cells_per_state": cells,
    }


@torch.no_grad()
def corridor_distances(
    encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    block: torch.Tensor,
    *,
    max_states: int = MAX_CLEAR_STATES,
    autocast: bool = True,
) -> dict:
    """How much single obstacles outside and inside the corridor move a representation.

    In (up to ``max_states``) clear-corridor states, an obstacle is added at one cell at a
    time (:func:`~torchrl_simmetric.analysis.obstacle_attention`):

    * ``outside``: mean latent l1 change for a cell outside the walled corridor, which the
      agent can never reach (ideally 0 for a controllability representation);
    * ``blocking``: mean change for a cell inside the corridor, which blocks it (fully at
      distance 1 from the agent, partly further away); ``blocking_by_distance`` per distance;
    * ``ratio`` = outside / blocking;
    * ``resampled_outside``: mean latent distance between two clear states, which differ in
      all their outside obstacles (how tight the "clear" cluster of Fig. 4 is).

    ``autocast``: bf16 autocast on the way (:func:`~torchrl_simmetric.analysis.encode`);
    ``False`` keeps float32, whose rounding is well below one obstacle's effect.
    """
    clear = (block < 0).nonzero().flatten()[:max_states]
    if len(clear) < 2:
        raise ValueError("corridor_distances needs at least 2 clear-corridor states; draw more states.")
    size = obstacles.shape[-1]
    row, first, last = CorridorLayout.geometry(size)
    attention = obstacle_attention(encoder, obstacles[clear], agent[clear], autocast=autocast)
    structure = corridor_structure(size)
    outside = attention[:, ~structure]
    inside = attention[:, row, first + 1 : last + 1]  # distance k = 1 .. last - first
    outside_mean = float(outside[~outside.isnan()].mean())
    by_distance = [float(v) for v in inside.nanmean(0)]
    blocking = float(inside.nanmean())
    z = encode(encoder, render_observation(obstacles[clear], agent[clear], None), autocast=autocast)
    pairwise = torch.cdist(z, z, p=1)[~torch.eye(len(clear), dtype=torch.bool)]
    return {
        "outside": outside_mean,
        "blocking": blocking,
        "ratio": outside_mean / max(blocking, 1e-12),
        "blocking_by_distance": by_distance,
        "resampled_outside": float(pairwise.mean()),
        "num_states": len(clear),
    }
