"""The point mass's expert: a damped-dynamics controller along a shortest cell path."""

from __future__ import annotations

import torch

from torchrl_simmetric.envs.grid import ACTION_DELTAS, distance_at
from torchrl_simmetric.envs.point_mass.mjcf import POINT_MASS_ACTIONS

__all__ = ["expert_action"]


def expert_action(
    position: torch.Tensor,
    velocity: torch.Tensor,
    goal: torch.Tensor,
    *,
    goal_cell: torch.Tensor,
    reached: torch.Tensor,
    planes: torch.Tensor,
    grid_size: int,
    top_speed: float,
    velocity_decay: float,
) -> torch.Tensor:
    """The action that best follows a shortest cell path to the goal, for every arena.

    Waypoints come from the BFS distance field of the episode's cell grid (``reached`` and
    ``planes``, see :func:`~torchrl_simmetric.envs.grid.distance_planes`): the target is the
    centre of the neighbouring cell one step closer to the goal, or the goal itself from the
    goal's cell. The controller wants a velocity of top speed ``gear / damping`` towards the
    target (slowing down within a cell of the goal) and picks, among the 8 accelerations
    (:data:`~torchrl_simmetric.envs.point_mass.POINT_MASS_ACTIONS`), the one whose velocity
    after one env step, predicted with the damped point-mass dynamics, is closest to it.

    Args:
        position, velocity: float ``[N, 2]`` (row, col): the agents' positions (cells) and
            velocities (cells per second).
        goal: float ``[N, 2]`` goal positions.

    Keyword Args:
        goal_cell: int64 ``[N, 2]`` the goals' cells.
        reached, planes: the BFS distance fields to the goals, as bitboards.
        grid_size: cells per side of the arenas.
        top_speed: ``gear / damping``, the terminal speed of an axis action (cells per second).
        velocity_decay: ``exp(-damping / mass * step_seconds)``: under damping, the share of
            the gap to the action's terminal velocity left after one env step.

    Returns:
        int64 ``[N]``.
    """
    g = grid_size
    cell = position.floor().long().clamp(0, g - 1)
    deltas = torch.tensor(ACTION_DELTAS, dtype=torch.int64)
    neighbours = cell.unsqueeze(1) + deltas  # [N, 4, 2]
    on_grid = ((neighbours >= 0) & (neighbours < g)).all(-1)
    dist = distance_at(reached, planes, neighbours.clamp(0, g - 1), width=g)
    dist = torch.where(on_grid, dist, torch.full_like(dist, g * g + 1))
    best = dist.argmin(-1)
    target = neighbours[torch.arange(len(cell)), best].float() + 0.5
    at_goal_cell = (cell == goal_cell).all(-1, keepdim=True)
    target = torch.where(at_goal_cell, goal, target)

    offset = target - position
    gap = offset.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    to_goal = (goal - position).norm(dim=-1, keepdim=True)
    speed = top_speed * torch.clamp(to_goal / 1.0, max=1.0).clamp_min(0.3)
    wanted = offset / gap * speed  # [N, 2]
    # Under damping the velocity relaxes exponentially towards the action's terminal velocity.
    terminal = torch.tensor(POINT_MASS_ACTIONS, dtype=torch.float32) * top_speed  # [8, 2]
    predicted = terminal + (velocity.unsqueeze(1) - terminal) * velocity_decay  # [N, 8, 2]
    error = (predicted - wanted.unsqueeze(1)).norm(dim=-1)
    return error.argmin(-1)
