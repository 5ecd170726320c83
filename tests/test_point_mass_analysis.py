"""Fig. 5 analysis on an encoder whose attention is known by construction."""

import torch
from torch import nn

from torchrl_simmetric.analysis.point_mass import (
    attention_by_motion,
    egocentric_attention,
    motion_direction,
    plot_figure5,
    towards_share,
)
from torchrl_simmetric.envs.point_mass import PALETTE


class RightHalfObstacles(nn.Module):
    """Counts obstacle-coloured pixels in the right half of the newest frame: it attends to
    obstacles to the agent's right (column offset > 0) and to nothing else."""

    def __init__(self):
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, obs):
        frame = obs[:, -3:].float()
        red = torch.tensor(PALETTE["obstacle"], dtype=torch.float32).view(1, 3, 1, 1)
        mask = (frame == red).all(1).float()
        return mask[..., mask.shape[-1] // 2 + 2 :].sum((-1, -2)).unsqueeze(-1) + 0 * self.dummy


def test_motion_groups():
    v = torch.tensor([[-1.0, 0.2], [2.0, -0.5], [0.1, -3.0], [0.0, 1.0]])
    assert motion_direction(v) == ["up", "down", "left", "right"]


def test_attention_sits_where_the_encoder_looks_and_the_share_follows_the_motion(tmp_path):
    g = torch.Generator().manual_seed(0)
    n, size = 6, 10
    obstacles = torch.rand(n, size, size, generator=g) < 0.15
    position = torch.full((n, 2), 5.5)
    obstacles[:, 5, 5] = False
    frames = torch.stack((position, position), 1)
    attention = egocentric_attention(RightHalfObstacles(), obstacles, frames, view_size=6.0, image_size=32)
    assert attention.shape == (n, 7, 7)
    left, right = attention[:, :, :3], attention[:, :, 4:]
    assert torch.nan_to_num(left).abs().max() == 0  # nothing to the left counts
    assert torch.nan_to_num(right).sum() > 0
    assert attention[:, 3, 3].isnan().all()  # the agent's own cell is never tested
    to_right = torch.tensor([[0.0, 1.0]]).expand(n, 2)
    assert towards_share(attention, to_right) == 1.0
    assert towards_share(attention, -to_right) == 0.0
    groups = attention_by_motion(attention, torch.tensor([[0.0, 1.0]] * 3 + [[-1.0, 0.0]] * 3))
    assert groups["right"][1] == 3 and groups["up"][1] == 3 and groups["down"][0] is None
    plot_figure5({"psi": groups, "phi": groups}, tmp_path / "figure5.png")
    assert (tmp_path / "figure5.png").stat().st_size > 0
