"""Obstacle attention in the Egocentric Point Mass by the agent's direction of motion (paper
Fig. 5): does a representation attend to the obstacles the agent is moving towards?"""

from __future__ import annotations

import math

import torch
from torch import nn

from torchrl_simmetric.analysis.attention import encode
from torchrl_simmetric.envs.point_mass import render_egocentric

__all__ = [
    "DIRECTIONS",
    "egocentric_attention",
    "motion_direction",
    "attention_by_motion",
    "towards_share",
    "plot_figure5",
]

#: Velocity groups of Fig. 5, as (row, col) unit directions (image up = row decreasing).
DIRECTIONS = {"up": (-1.0, 0.0), "down": (1.0, 0.0), "left": (0.0, -1.0), "right": (0.0, 1.0)}


def motion_direction(velocity: torch.Tensor) -> list[str]:
    """The Fig. 5 group of each velocity ``[N, 2]``: the axis direction it is closest to."""
    names = list(DIRECTIONS)
    axes = torch.tensor([DIRECTIONS[k] for k in names])
    return [names[i] for i in (velocity.float().cpu() @ axes.t()).argmax(-1).tolist()]


@torch.no_grad()
def egocentric_attention(
    encoder: nn.Module,
    obstacles: torch.Tensor,
    frame_positions: torch.Tensor,
    *,
    view_size: float,
    image_size: int,
    agent_radius: float = 0.3,
    batch_size: int = 1024,
) -> torch.Tensor:
    """Obstacle attention of ``encoder`` in point-mass states, on an egocentric grid of cells.

    For each state and each free cell in view that an obstacle could occupy (not touching the
    agent): the l1 change of the representation when that cell becomes an obstacle, every
    stacked frame re-rendered with the goal masked, as the encoders were trained. The value is
    filed under the cell's offset from the agent, rounded to whole cells, so the maps of all
    states share one egocentric grid ``[2 R + 1, 2 R + 1]`` (R = cells from the centre to the
    window's edge; the centre is the agent's own cell).

    Args:
        obstacles: bool ``[N, G, G]``.
        frame_positions: float ``[N, k, 2]`` agent positions of the stacked frames (the last
            one is the current position).

    Returns:
        float32 ``[N, 2 R + 1, 2 R + 1]``, NaN where no cell was tested.
    """
    # Rendered on the CPU; `encode` moves the frames to the encoder's device.
    obstacles, frame_positions = obstacles.cpu(), frame_positions.cpu()
    n, size = obstacles.shape[0], obstacles.shape[-1]
    k = frame_positions.shape[1]
    radius = int(math.ceil(view_size / 2))
    width = 2 * radius + 1
    position = frame_positions[:, -1].float()

    def frames(obst, positions):  # [M, G, G], [M, k, 2] -> [M, 3 k, S, S]
        m = obst.shape[0]
        out = render_egocentric(
            obst.repeat_interleave(k, 0),
            positions.reshape(m * k, 2),
            None,
            image_size=image_size,
            view_size=view_size,
            agent_radius=agent_radius,
        )
        return out.reshape(m, 3 * k, image_size, image_size)

    z0 = encode(encoder, frames(obstacles, frame_positions), batch_size=batch_size)
    out = torch.full((n, width, width), float("nan"))
    rows, cols = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    centres = torch.stack((rows, cols), -1).reshape(-1, 2).float() + 0.5  # [G*G, 2]
    for i in range(n):
        offset = centres - position[i]
        gap = (offset.abs() - 0.5).clamp_min(0).norm(dim=-1)  # agent centre to the cell's box
        candidates = (~obstacles[i].reshape(-1)) & (offset.abs().max(-1).values < view_size / 2 + 0.5)
        candidates &= gap > agent_radius
        cells = candidates.nonzero().flatten()
        if not len(cells):
            continue
        variants = obstacles[i].expand(len(cells), size, size).clone()
        variants.view(len(cells), -1)[torch.arange(len(cells)), cells] = True
        z = encode(encoder, frames(variants, frame_positions[i].expand(len(cells), k, 2)), batch_size=batch_size)
        change = (z - z0[i]).abs().sum(-1).cpu()
        grid = offset[cells].round().long() + radius
        inside = ((grid >= 0) & (grid < width)).all(-1)
        sums = torch.zeros(width * width).index_add_(0, (grid[inside, 0] * width + grid[inside, 1]), change[inside])
        counts = torch.zeros(width * width).index_add_(
            0, (grid[inside, 0] * width + grid[inside, 1]), torch.ones(int(inside.sum()))
        )
        out[i] = torch.where(counts > 0, sums / counts.clamp_min(1), torch.full_like(sums, float("nan"))).view(
            width, width
        )
    return out


def attention_by_motion(attention: torch.Tensor, velocity: torch.Tensor, min_speed: float = 0.2) -> dict:
    """Mean egocentric attention map per motion group of Fig. 5 (states slower than
    ``min_speed`` are left out): ``{group: (map [W, W] or None, number of states)}``."""
    moving = velocity.float().norm(dim=-1) >= min_speed
    groups = motion_direction(velocity)
    out = {}
    for name in DIRECTIONS:
        members = torch.tensor([g == name for g in groups]) & moving
        out[name] = (attention[members].nanmean(0) if bool(members.any()) else None, int(members.sum()))
    return out


def towards_share(attention: torch.Tensor, velocity: torch.Tensor, min_speed: float = 0.2) -> float:
    """Share of the attention that lies in the half-plane the agent moves towards.

    Per state (faster than ``min_speed``): the summed attention over egocentric cells whose
    offset has a positive dot product with the velocity, divided by that over cells with a
    non-zero dot product (the two half-planes); averaged over states. 0.5 means no preference.
    """
    attention, velocity = attention.cpu(), velocity.cpu()
    n, width, _ = attention.shape
    radius = width // 2
    offsets = torch.stack(torch.meshgrid(torch.arange(width), torch.arange(width), indexing="ij"), -1).float() - radius
    shares = []
    for i in range(n):
        v = velocity[i].float()
        if v.norm() < min_speed:
            continue
        dot = offsets @ v
        values = torch.nan_to_num(attention[i], nan=0.0)
        ahead, behind = values[dot > 1e-6].sum(), values[dot < -1e-6].sum()
        if ahead + behind > 0:
            shares.append(float(ahead / (ahead + behind)))
    return sum(shares) / len(shares) if shares else float("nan")


def plot_figure5(maps: dict[str, dict], path, title: str | None = None) -> None:
    """The 2 x 4 picture of Fig. 5: one row per encoder (``{"psi": groups, "phi": groups}`` of
    :func:`attention_by_motion`), one column per motion group; the agent at the centre."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(maps), len(DIRECTIONS), figsize=(2.6 * len(DIRECTIONS), 2.6 * len(maps)), squeeze=False
    )
    for row, (encoder, groups) in enumerate(maps.items()):
        for col, name in enumerate(DIRECTIONS):
            ax = axes[row, col]
            image, count = groups[name]
            if image is not None:
                ax.imshow(image.numpy(), cmap="viridis")
                c = image.shape[0] // 2
                dr, dc = DIRECTIONS[name]
                ax.arrow(c, c, 1.5 * dc, 1.5 * dr, color="white", head_width=0.4, length_includes_head=True)
            ax.set_title(f"{encoder}: moving {name} (n={count})", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
