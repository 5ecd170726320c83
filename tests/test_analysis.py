import math

import pytest
import torch
from torch import nn

from torchrl_simmetric.analysis import attention_by_distance, corridor_distances, corridor_states, obstacle_attention
from torchrl_simmetric.envs import CorridorLayout


class ObstacleChannel(nn.Module):
    """A transparent 'encoder': the flattened obstacle channel, optionally a window of it."""

    def __init__(self, mask=None):
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(1))  # gives the module a device
        self.mask = mask

    def forward(self, obs):
        channel = obs[:, 0]
        if self.mask is not None:
            channel = channel * self.mask
        return channel.flatten(1)


def test_obstacle_attention_is_the_l1_change_per_cell():
    obstacles = torch.zeros(2, 5, 5, dtype=torch.bool)
    obstacles[0, 0, 0] = obstacles[1, 4, 4] = True
    agent = torch.tensor([[2, 2], [0, 1]])
    goal = torch.tensor([[4, 4], [3, 3]])
    att = obstacle_attention(ObstacleChannel(), obstacles, agent, goal, autocast=False)
    # Adding an obstacle flips one entry from -1 to 1: an l1 change of exactly 2.
    for i in range(2):
        excluded = obstacles[i].clone()
        excluded[tuple(agent[i])] = excluded[tuple(goal[i])] = True
        assert att[i][excluded].isnan().all()
        assert torch.allclose(att[i][~excluded], torch.tensor(2.0))


def test_attention_by_distance_averages_rings():
    agent = torch.tensor([[1, 1], [3, 0]])
    rows = torch.arange(5).view(1, 5, 1)
    cols = torch.arange(5).view(1, 1, 5)
    dist = ((rows - agent[:, 0].view(-1, 1, 1)).abs() + (cols - agent[:, 1].view(-1, 1, 1)).abs()).float()
    att = dist * 3.0
    att[0, 0, 0] = float("nan")
    profile = attention_by_distance(att, agent, max_distance=6)
    assert torch.allclose(profile, torch.arange(7).float() * 3.0)
    assert math.isnan(attention_by_distance(att, agent, max_distance=9)[9])


def test_corridor_distances_separate_outside_from_blocking():
    obstacles, agent, block = corridor_states(120, grid_size=12, num_obstacles=8, seed=0)
    row, first, last = CorridorLayout.geometry(12)
    inside = torch.zeros(12, 12)
    inside[row, first : last + 1] = 1.0
    # An encoder that sees only the corridor ignores the outside obstacles entirely...
    blind = corridor_distances(ObstacleChannel(inside), obstacles, agent, block)
    assert blind["outside"] == 0.0 and blind["blocking"] == 2.0 and blind["ratio"] == 0.0
    assert blind["resampled_outside"] == 0.0 and blind["blocking_by_distance"] == [2.0] * (last - first)
    # ...while one that sees the whole map is moved by both, equally per obstacle.
    full = corridor_distances(ObstacleChannel(), obstacles, agent, block)
    assert full["outside"] == 2.0 and full["ratio"] == 1.0 and full["resampled_outside"] > 0


def test_latent_spread_is_the_mean_per_dimension_std():
    from torchrl_simmetric.analysis import latent_spread

    encoder = nn.Linear(2, 2, bias=False)
    with torch.no_grad():
        encoder.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 3.0]]))
    # Latents [[0, 0], [2, 6]]: per-dimension (unbiased) std sqrt(2) and sqrt(18), mean 2 sqrt(2).
    assert latent_spread(encoder, torch.tensor([[0.0, 0.0], [2.0, 2.0]])) == pytest.approx(2 * 2**0.5)


def test_exact_corridor_ratio_is_zero_when_the_base_distance_ignores_obstacles():
    from torchrl_simmetric.analysis import exact_corridor_ratio

    class AgentOnly(nn.Module):  # C depends on the agent's cell alone
        def __init__(self):
            super().__init__()
            self.scale = nn.Parameter(torch.ones(()))

        def forward(self, observation):
            return observation[:, 1].flatten(1) * self.scale

    obstacles, agent, block = corridor_states(12, grid_size=8, num_obstacles=4, seed=0)
    out = exact_corridor_ratio(AgentOnly(), obstacles, agent, block, max_states=2, cells=3)
    # Outside obstacles change neither the reachable dynamics nor C: exactly 0; corridor cells block moves.
    assert out["outside"] == pytest.approx(0.0, abs=1e-9) and out["blocking"] > 0 and out["ratio"] < 1e-9
    assert out["num_states"] == 2
