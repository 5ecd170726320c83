"""The paper's Egocentric Point Mass: Nav2D's task with MuJoCo point-mass physics and an
egocentric camera, as a batched TorchRL environment.

Modules: :mod:`.mjcf` (the MuJoCo model, the actions, the palette), :mod:`.render` (the torch
rasteriser, the goal line, MuJoCo's camera), :mod:`.env` (:class:`EgocentricPointMassEnv`)
and :mod:`.expert` (its shortest-path controller).
"""

from torchrl_simmetric.envs.point_mass.env import EgocentricPointMassEnv
from torchrl_simmetric.envs.point_mass.mjcf import PALETTE, PARKED, POINT_MASS_ACTIONS, point_mass_xml
from torchrl_simmetric.envs.point_mass.render import draw_goal_line, render_egocentric

__all__ = [
    "EgocentricPointMassEnv",
    "POINT_MASS_ACTIONS",
    "PALETTE",
    "PARKED",
    "draw_goal_line",
    "point_mass_xml",
    "render_egocentric",
]
