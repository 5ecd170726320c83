import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_simmetric.analysis import exact_recursive_metric
from torchrl_simmetric.modules import ForwardModel
from torchrl_simmetric.objectives import RecursiveMetricLoss


def test_fixed_point_of_a_three_state_mdp_solved_by_hand():
    # T(s, a) for 3 states, 2 actions; C is |i - j|. With gamma = 0.5 and the mean reduction,
    # eq. 2 is the linear system d01 = 1/2 + d12/4, d12 = 1/2 + d02/4, d02 = 1 + d12/4 + d02/4.
    T = torch.tensor([[1, 0], [2, 0], [2, 2]])
    C = torch.tensor([[0.0, 1, 2], [1, 0, 1], [2, 1, 0]])
    d = exact_recursive_metric(T, C, gamma=0.5)
    d02 = 1.125 / 0.6875
    d12 = 0.5 + d02 / 4
    d01 = 0.5 + d12 / 4
    expected = torch.tensor([[0, d01, d02], [d01, 0, d12], [d02, d12, 0]], dtype=torch.float64)
    assert torch.allclose(d, expected, atol=1e-9)


def test_metric_properties():
    g = torch.Generator().manual_seed(0)
    T = torch.randint(0, 7, (7, 3), generator=g)
    x = torch.rand(7, 4, generator=g)
    C = torch.cdist(x, x, p=1)
    d_mean = exact_recursive_metric(T, C, gamma=0.75)
    d_max = exact_recursive_metric(T, C, gamma=0.75, action_reduction="max")
    for d in (d_mean, d_max):
        assert torch.allclose(d, d.T) and torch.all(d.diagonal() == 0)
        # Triangle inequality holds, as for any bisimulation-style metric.
        assert (d.unsqueeze(2) <= d.unsqueeze(1) + d.unsqueeze(0).transpose(1, 2) + 1e-9).all()
    assert (d_max >= d_mean - 1e-12).all()
    # gamma = 0 leaves only the base distance.
    assert torch.allclose(exact_recursive_metric(T, C, gamma=0.0), C.double())
    # An action-dependent C of identical slices is the same as C.
    same = exact_recursive_metric(T, C.unsqueeze(-1).expand(7, 7, 3), gamma=0.75)
    assert torch.allclose(same, d_mean)
    with pytest.raises(ValueError, match="gamma"):
        exact_recursive_metric(T, C, gamma=1.0)


def train_on_tabular_mdp(gamma, reduction, steps=1500, num_states=10, num_actions=3, seed=0):
    """Train RecursiveMetricLoss on one-hot states (linear encoder, learned forward model,
    fixed linear base encoder) and return (learned, exact) pairwise distances."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    T = torch.randint(0, num_states, (num_states, num_actions), generator=g)
    psi = nn.Linear(num_states, 6, bias=False)
    with torch.no_grad():
        psi.weight.copy_(torch.rand(6, num_states, generator=g))
    eye = torch.eye(num_states)
    C = torch.cdist(psi(eye), psi(eye), p=1).detach()
    exact = exact_recursive_metric(T, C, gamma=gamma, action_reduction=reduction).float()

    phi = nn.Linear(num_states, 64, bias=False)
    forward_model = ForwardModel(64, num_actions)
    loss = RecursiveMetricLoss(
        phi,
        forward_model,
        base_encoder=psi,
        num_actions=num_actions,
        gamma=gamma,
        action_reduction=reduction,
    )
    updater = SoftUpdate(loss, tau=0.02)
    opt_phi = torch.optim.Adam(loss.encoder_network_params.values(True, True), lr=1e-3)
    opt_fwd = torch.optim.Adam(forward_model.parameters(), lr=1e-3)
    s = torch.arange(num_states).repeat_interleave(num_actions)
    a = torch.arange(num_actions).repeat(num_states)
    batch = TensorDict({"observation": eye[s], "action": a, ("next", "observation"): eye[T[s, a]]}, [len(s)])
    for _ in range(steps):
        out = loss(batch)
        opt_phi.zero_grad()
        opt_fwd.zero_grad()
        (out["loss_metric"] + out["loss_forward"]).backward()
        opt_phi.step()
        opt_fwd.step()
        updater.step()
    learned = torch.cdist(phi(eye), phi(eye), p=1).detach()
    iu = torch.triu_indices(num_states, num_states, 1)
    return learned[iu[0], iu[1]], exact[iu[0], iu[1]]


@pytest.mark.slow
@pytest.mark.parametrize("gamma", [0.5, 0.75])
@pytest.mark.parametrize("reduction", ["mean", "max"])
def test_loss_learns_the_exact_metric(gamma, reduction):
    learned, exact = train_on_tabular_mdp(gamma, reduction)
    pearson = torch.corrcoef(torch.stack([learned, exact]))[0, 1]
    relative_error = (learned - exact).abs().mean() / exact.mean()
    assert pearson >= 0.95, pearson
    assert relative_error <= 0.1, relative_error


class _AgentOnly(torch.nn.Module):
    """A base encoder that sees only the agent channel: C depends on the agent's cell alone."""

    def __init__(self):
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(()))

    def forward(self, observation):
        return observation[:, 1].flatten(1) * self.scale


def test_exact_obstacle_attention_is_zero_for_unreachable_cells_and_falls_with_distance():
    from torchrl_simmetric.analysis import exact_obstacle_attention

    obstacles = torch.zeros(5, 5, dtype=torch.bool)
    obstacles[:, 2] = True  # a wall: columns 3 and 4 cannot be reached from (0, 0)
    cells = torch.tensor([[0, 1], [4, 1], [2, 4]])  # next to the agent, 5 steps away, behind the wall
    near, far, unreachable = exact_obstacle_attention(_AgentOnly(), obstacles, torch.tensor([0, 0]), cells).tolist()
    # Behind the wall the dynamics the agent can reach are unchanged and C ignores obstacles: d = 0.
    assert unreachable == pytest.approx(0.0, abs=1e-9)
    # A blocking obstacle changes where the agent goes; sooner (next to it) weighs more than later.
    assert near > far > 0
