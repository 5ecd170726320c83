"""Egocentric frames of the point mass: the torch rasteriser, the goal line, MuJoCo's camera."""

from __future__ import annotations

import mujoco
import torch

from torchrl_simmetric.envs.point_mass.mjcf import PALETTE

__all__ = ["MujocoCamera", "draw_goal_line", "render_egocentric"]

_CLASSES = {name: i for i, name in enumerate(PALETTE)}  # row of each class in the colour table


def render_egocentric(
    obstacles: torch.Tensor,
    position: torch.Tensor,
    goal: torch.Tensor | None,
    *,
    image_size: int = 64,
    view_size: float = 6.0,
    goal_radius: float = 0.5,
    agent_radius: float = 0.3,
) -> torch.Tensor:
    """Egocentric RGB frames of a batch of arenas: uint8 ``[N, 3, S, S]``.

    A vectorised rasteriser of the known geometry. Each pixel centre is mapped to arena
    coordinates (the agent at the image centre, image rows along the arena's row axis, a
    square window of ``view_size`` cells) and coloured (:data:`PALETTE`) by what lies there:
    the cell's obstacle or free floor, or the outside of the walls; then the goal disk, the
    agent disk, and a one-pixel black line from the centre towards the goal (as long as the
    distance to the goal, or the window, allows) are drawn over it. ``goal=None`` draws
    neither goal nor line (the datasets' masked observations).

    Args:
        obstacles: bool ``[N, G, G]`` obstacle cells.
        position: float ``[N, 2]`` agent positions (row, col) in cell units.
        goal: float ``[N, 2]`` goal positions, or None.
    """
    n, size = obstacles.shape[0], obstacles.shape[-1]
    dev, s = position.device, image_size
    pixel = view_size / s
    offsets = (torch.arange(s, device=dev, dtype=torch.float32) + 0.5) * pixel - view_size / 2
    position = position.to(torch.float32)
    row = position[:, 0, None] + offsets  # [N, S] arena row of each image row
    col = position[:, 1, None] + offsets  # [N, S] arena column of each image column
    colours = torch.tensor(list(PALETTE.values()), dtype=torch.uint8, device=dev)
    # The view is axis-aligned: a pixel's cell row depends on its image row only and its cell
    # column on its image column, so the floor is the cells' colours (padded with the outside
    # colour) with their columns gathered ([N, 3, wide, S], small), then whole pixel rows
    # picked by one index_select (row copies, several times faster than a per-pixel gather).
    pad = int(view_size / 2) + 2
    wide = size + 2 * pad
    cell_rgb = colours[_CLASSES["outside"]].view(1, 3, 1, 1).repeat(n, 1, wide, wide)
    inner = torch.where(
        obstacles.to(dev).unsqueeze(1),
        colours[_CLASSES["obstacle"]].view(1, 3, 1, 1),
        colours[_CLASSES["free"]].view(1, 3, 1, 1),
    )
    cell_rgb[:, :, pad:-pad, pad:-pad] = inner
    r = (row.floor().long() + pad).clamp(0, wide - 1)
    c = (col.floor().long() + pad).clamp(0, wide - 1)
    columns = cell_rgb.gather(3, c.view(n, 1, 1, s).expand(n, 3, wide, s))  # [N, 3, wide, S]
    first_row = (torch.arange(n * 3, device=dev) * wide).view(n, 3, 1)  # of each (arena, channel)
    image = columns.view(n * 3 * wide, s).index_select(0, (first_row + r.view(n, 1, s)).view(-1)).view(n, 3, s, s)
    flat = image.view(n, 3, s * s)
    centre = (s // 2) * s + s // 2  # pixels to skip are sent here; the agent and line cover it
    if goal is not None:
        # The goal disk: only the pixels of a small box around it are tested, then painted.
        goal = goal.to(dev, torch.float32)
        box = int(2 * goal_radius / pixel) + 3
        rel = (goal - position + view_size / 2) / pixel - 0.5  # goal centre in pixel units [N, 2]
        corner = (rel - goal_radius / pixel).floor().long()  # [N, 2]
        steps = torch.arange(box, device=dev)
        i = corner[:, :1] + steps  # [N, box]
        j = corner[:, 1:] + steps
        near = (i.unsqueeze(-1) - rel[:, :1, None]).square() + (j.unsqueeze(-2) - rel[:, 1:, None]).square()
        inside = near <= (goal_radius / pixel) ** 2
        inside &= ((i >= 0) & (i < s)).unsqueeze(-1) & ((j >= 0) & (j < s)).unsqueeze(-2)
        index = torch.where(inside, i.unsqueeze(-1) * s + j.unsqueeze(-2), centre).view(n, 1, -1)
        flat.scatter_(
            2,
            index.expand(n, 3, -1),
            colours[_CLASSES["goal"]].view(1, 3, 1).expand(n, 3, index.shape[-1]).contiguous(),
        )
    agent = (offsets.view(-1, 1).square() + offsets.view(1, -1).square() <= agent_radius**2).flatten()
    flat[:, :, agent.nonzero().flatten()] = colours[_CLASSES["agent"]].view(1, 3, 1)
    if goal is not None:
        draw_goal_line(image, position, goal, view_size=view_size)
    return image


def draw_goal_line(image: torch.Tensor, position: torch.Tensor, goal: torch.Tensor, *, view_size: float) -> None:
    """Draw, in place, a one-pixel black line from the centre of egocentric frames
    (uint8 ``[N, 3, S, S]``) towards ``goal``, as long as the distance to the goal or the window
    allows (sampled every half pixel)."""
    n, _, s, _ = image.shape
    dev, pixel = image.device, view_size / s
    towards = goal.to(dev, torch.float32) - position.to(dev, torch.float32)
    length = towards.norm(dim=-1, keepdim=True)  # [N, 1]
    unit = towards / length.clamp_min(1e-6)
    t = torch.arange(0, 2 * s, device=dev, dtype=torch.float32) * (pixel / 2)
    t = torch.minimum(t, length.clamp(max=view_size))  # points past the end repeat the last one
    i = ((t * unit[:, :1] + view_size / 2) / pixel).floor().long()
    j = ((t * unit[:, 1:] + view_size / 2) / pixel).floor().long()
    on = (i >= 0) & (i < s) & (j >= 0) & (j < s)
    centre = (s // 2) * s + s // 2
    index = torch.where(on, i * s + j, torch.full_like(i, centre))  # off-image points -> centre
    image.view(n, 3, s * s).scatter_(2, index.unsqueeze(1).expand(n, 3, -1), 0)  # the line is black


class MujocoCamera:
    """MuJoCo's own orthographic camera on the agent (the model's ``"egocentric"`` camera, see
    :func:`~torchrl_simmetric.envs.point_mass.point_mass_xml`), with the goal line drawn over
    its frames as :func:`render_egocentric` draws it.

    Needs an OpenGL context (``MUJOCO_GL=egl`` on a headless machine); slow on a CPU
    (software OpenGL).

    Args:
        model: the compiled ``MjModel`` of the arenas.
        image_size: side of the frames, in pixels.
    """

    def __init__(self, model: mujoco.MjModel, image_size: int):
        self._model = model
        self._renderer = mujoco.Renderer(model, image_size, image_size)

    def __call__(self, datas, position: torch.Tensor, goal: torch.Tensor, *, view_size: float) -> torch.Tensor:
        """uint8 ``[n, 3, S, S]`` frames of the arenas ``datas`` (``MjData``), on the device of
        ``position`` (float ``[n, 2]``, the agents' positions) and ``goal`` (float ``[n, 2]``)."""
        frames = []
        for data in datas:
            # After mj_step the poses are those before the last integration: bring them to qpos.
            mujoco.mj_kinematics(self._model, data)
            self._renderer.update_scene(data, camera="egocentric")
            frames.append(torch.from_numpy(self._renderer.render().copy()).permute(2, 0, 1))
        image = torch.stack(frames).to(position.device)
        draw_goal_line(image, position, goal, view_size=view_size)
        return image
