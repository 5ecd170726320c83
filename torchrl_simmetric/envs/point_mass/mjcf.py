"""The point mass's MuJoCo model: the MJCF builder, the action accelerations and the palette."""

from __future__ import annotations

__all__ = ["PALETTE", "PARKED", "POINT_MASS_ACTIONS", "point_mass_xml"]

#: Acceleration direction of each action, (row axis, column axis): the released code's order.
POINT_MASS_ACTIONS = ((-1, 0), (0, -1), (0, 1), (1, 0), (1, 1), (-1, -1), (-1, 1), (1, -1))

#: Colours (uint8 RGB) of the egocentric image, by class.
PALETTE = {
    "free": (235, 235, 235),
    "obstacle": (200, 40, 40),
    "outside": (90, 90, 90),  # beyond the arena's walls
    "goal": (40, 80, 220),
    "agent": (40, 170, 60),
    "line": (0, 0, 0),  # the goal-direction line
}


def _rgba(name: str, alpha: float = 1.0) -> str:
    return " ".join(f"{v / 255:.6f}" for v in PALETTE[name]) + f" {alpha}"


#: Where unused obstacle boxes wait: far below the floor, out of reach and out of view.
PARKED = (-100.0, -100.0, -50.0)


def point_mass_xml(
    grid_size: int,
    *,
    num_boxes: int,
    agent_radius: float,
    mass: float,
    damping: float,
    gear: float,
    timestep: float,
    view_size: float = 6.0,
    goal_radius: float = 0.5,
) -> str:
    """MJCF of the arena: a planar point mass (two slide joints with damping, one motor each),
    four walls around ``[0, G] x [0, G]`` and ``num_boxes`` unit obstacle boxes on mocap bodies,
    parked out of reach below the floor. At reset each arena moves as many boxes as its layout
    has obstacle cells onto those cells (``MjData.mocap_pos``), so one model, compiled once,
    serves every arena, and the collision search only sees the boxes an arena can use.

    For MuJoCo's own camera (``renderer="mujoco"``) the model also holds floor planes, a goal
    disk and an orthographic camera riding on the agent, looking down with the image rows
    along the row axis, lit by a pure ambient headlight so that the colours are
    :data:`PALETTE`'s."""
    g = float(grid_size)
    half = g / 2
    walls = [
        (half, -0.5, half + 1, 0.5),
        (half, g + 0.5, half + 1, 0.5),  # x = row axis, y = col axis
        (-0.5, half, 0.5, half + 1),
        (g + 0.5, half, 0.5, half + 1),
    ]
    wall_xml = "\n".join(
        f'    <geom name="wall{i}" type="box" pos="{x} {y} 0" size="{sx} {sy} 0.5" rgba="{_rgba("outside")}"/>'
        for i, (x, y, sx, sy) in enumerate(walls)
    )
    parked = " ".join(str(v) for v in PARKED)
    cell_xml = "\n".join(
        f'    <body name="obstacle_{k}" mocap="true" pos="{parked}">'
        f'<geom type="box" size="0.5 0.5 0.5" rgba="{_rgba("obstacle")}"/></body>'
        for k in range(num_boxes)
    )
    return f"""<mujoco model="egocentric_point_mass">
  <option timestep="{timestep}" gravity="0 0 0" integrator="implicitfast"/>
  <visual>
    <headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/>
    <quality shadowsize="0" offsamples="0"/>
  </visual>
  <worldbody>
    <geom name="outside" type="plane" pos="{half} {half} -1" size="{g + 2 * view_size} {g + 2 * view_size} 0.1"
          contype="0" conaffinity="0" rgba="{_rgba("outside")}"/>
    <geom name="floor" type="plane" pos="{half} {half} -0.5" size="{half} {half} 0.1"
          contype="0" conaffinity="0" rgba="{_rgba("free")}"/>
    <body name="goal" mocap="true" pos="0.5 0.5 -0.49">
      <geom type="cylinder" size="{goal_radius} 0.005" contype="0" conaffinity="0" rgba="{_rgba("goal")}"/>
    </body>
{wall_xml}
{cell_xml}
    <body name="agent">
      <joint name="row" type="slide" axis="1 0 0" damping="{damping}"/>
      <joint name="col" type="slide" axis="0 1 0" damping="{damping}"/>
      <geom name="agent" type="sphere" size="{agent_radius}" mass="{mass}" rgba="{_rgba("agent")}"/>
      <camera name="egocentric" pos="0 0 5" xyaxes="0 1 0 -1 0 0" projection="orthographic" fovy="{view_size}"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="row" gear="{gear}" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="col" gear="{gear}" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
