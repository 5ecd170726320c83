"""MLPEncoder: shapes, errors, fresh latents on CartPole states, the exact output rescale."""

import pytest
import torch

from torchrl_simmetric.modules import MLPEncoder


@pytest.fixture(scope="module")
def cartpole_states():
    """1,000 CartPole-v1 states from stock TorchRL GymEnv rollouts under a random policy."""
    pytest.importorskip("gymnasium")
    from torchrl.envs import GymEnv

    env = GymEnv("CartPole-v1")
    env.set_seed(0)
    torch.manual_seed(0)
    return env.rollout(1_000, break_when_any_done=False)["observation"]  # random actions, resets inside


def test_shapes_for_any_leading_batch_dims():
    enc = MLPEncoder(4, latent_dim=16, hidden=(32,))
    assert enc.latent_dim == 16 and enc.observation_shape == (4,)
    assert enc(torch.randn(8, 4)).shape == (8, 16)  # a replay buffer's [B]
    assert enc(torch.randn(5, 8, 4)).shape == (5, 8, 16)  # a collector's [T, B]
    assert enc(torch.randn(4)).shape == (16,)  # one state
    # The output is linear, hidden layers ReLU; weights He-normal, biases zero.
    linears = [m for m in enc.net if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [32, 16] and not isinstance(enc.net[-1], torch.nn.ReLU)
    assert all(bool((m.bias == 0).all()) for m in linears)


def test_config_rebuilds_the_encoder():
    enc = MLPEncoder(6, latent_dim=8, hidden=(16, 12))
    assert enc.config == {"in_features": 6, "latent_dim": 8, "hidden": [16, 12]}
    twin = MLPEncoder(**enc.config)
    twin.load_state_dict(enc.state_dict())
    x = torch.randn(3, 6)
    torch.testing.assert_close(twin(x), enc(x))
    enc.config["hidden"].append(99)  # a copy: the encoder's own config is unchanged
    assert enc.config["hidden"] == [16, 12]


def test_wrong_shapes_and_dtypes_are_refused_with_the_fix():
    enc = MLPEncoder(4)
    with pytest.raises(ValueError, match=r"built for observations of shape \(4,\), got \(5,\).*observation spec"):
        enc(torch.randn(8, 5))
    with pytest.raises(ValueError, match="built for observations"):
        enc(torch.tensor(1.0))
    with pytest.raises(TypeError, match=r"float32 observations, got torch.int64: convert them with .float\(\)"):
        enc(torch.zeros(8, 4, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.float64.*DoubleToFloat"):
        enc(torch.zeros(8, 4, dtype=torch.float64))
    for bad in (0, 4.0, True, (4,)):
        with pytest.raises(ValueError, match="in_features must be a positive int"):
            MLPEncoder(bad)
    with pytest.raises(ValueError, match="latent_dim and the hidden widths"):
        MLPEncoder(4, latent_dim=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fresh_latents_vary_on_cartpole_states_and_none_is_constant(cartpole_states, seed):
    torch.manual_seed(seed)
    enc = MLPEncoder(cartpole_states.shape[-1])
    with torch.no_grad():
        std = enc(cartpole_states).std(0)
    # Typical dims vary on the scale of the states (their std is 0.09-0.8 per dim) ...
    assert 0.1 < float(std.median()) < 10 and 0.1 < float(std.mean()) < 10, std
    # ... and every dim varies: none is dead (the output has no ReLU), none blows up.
    assert 0.02 < float(std.min()) and float(std.max()) < 10, std


def test_scale_output_is_exact_and_keeps_distance_ratios(cartpole_states):
    torch.manual_seed(0)
    enc = MLPEncoder(4)
    with torch.no_grad():
        before = enc(cartpole_states)
        enc.scale_output_(3.7)
        after = enc(cartpole_states)
    torch.testing.assert_close(after, 3.7 * before, rtol=1e-5, atol=1e-5)  # float32 rounding only
    d_before, d_after = torch.cdist(before, before, p=1), torch.cdist(after, after, p=1)
    torch.testing.assert_close(d_after, 3.7 * d_before, rtol=1e-4, atol=1e-4)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="must be > 0"):
            enc.scale_output_(bad)


def test_trains_as_psi_in_the_inverse_dynamics_loss_on_collector_batches(cartpole_states):
    """Leading [T, B] dims and one-hot actions straight from a GymEnv, as the losses take them."""
    from torchrl.envs import GymEnv

    from torchrl_simmetric.modules import InverseDynamicsHead
    from torchrl_simmetric.objectives import InverseDynamicsLoss

    env = GymEnv("CartPole-v1")
    env.set_seed(1)
    torch.manual_seed(1)
    batch = env.rollout(512, break_when_any_done=False).reshape(8, 64)  # [T, B], one-hot int64 actions
    psi = MLPEncoder(4, latent_dim=16, hidden=(64, 64))
    loss = InverseDynamicsLoss(psi, InverseDynamicsHead(psi.latent_dim, 2, hidden=64), action_spec=env.action_spec)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    for _ in range(100):
        out = loss(batch)
        optim.zero_grad()
        out["loss_inverse"].backward()
        optim.step()
    assert float(loss(batch)["accuracy"]) > 0.9  # (x, x') tells CartPole's push direction apart
