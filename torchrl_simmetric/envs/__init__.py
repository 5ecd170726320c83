"""Environments: the batched Nav2D grid world, its layouts, the egocentric point mass, and
JointAction (one Categorical action over ActionDiscretizer's per-dim indices)."""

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
from torchrl_simmetric.envs.transforms import JointAction

__all__ = [
    "ACTION_DELTAS",
    "CorridorLayout",
    "EgocentricPointMassEnv",
    "JointAction",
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
