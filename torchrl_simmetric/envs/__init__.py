"""Environments: the batched Nav2D grid world, its layouts, and the egocentric point mass."""

from torchrl_simmetric.envs.grid import ACTION_DELTAS, MAX_GRID_SIZE, bfs_distance, is_reachable, render_observation
from torchrl_simmetric.envs.layouts import (
    CorridorLayout,
    LayoutSample,
    Nav2DLayout,
    Nav2DParams,
    RandomLayout,
    available_layouts,
    get_layout,
    register_layout,
)
from torchrl_simmetric.envs.nav2d import Nav2DEnv
from torchrl_simmetric.envs.point_mass import EgocentricPointMassEnv, render_egocentric

__all__ = [
    "ACTION_DELTAS",
    "CorridorLayout",
    "EgocentricPointMassEnv",
    "LayoutSample",
    "Nav2DEnv",
    "Nav2DLayout",
    "Nav2DParams",
    "RandomLayout",
    "MAX_GRID_SIZE",
    "available_layouts",
    "is_reachable",
    "bfs_distance",
    "get_layout",
    "register_layout",
    "render_egocentric",
    "render_observation",
]
