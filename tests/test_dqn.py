"""The DQN + HER loop: greedy evaluation, and the from-scratch sanity runs (8 x 8, and 6 x 6 for the
released code's hindsight mode)."""

import math

import pytest
import torch

from torchrl_simmetric.dqn import DQNSettings, Stopwatch, greedy_success_rate, rescale_latent, train_dqn_her
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.modules import CoordConvEncoder

EMPTY_8x8 = dict(grid_size=8, num_obstacles=0, min_goal_dist=4, max_steps=30)
EMPTY_6x6 = dict(grid_size=6, num_obstacles=0, min_goal_dist=3, max_steps=20)


def test_rescale_latent_scales_the_output_exactly_and_to_unit_spread():
    torch.manual_seed(0)
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    obs = Nav2DEnv(**EMPTY_8x8, batch_size=(64,), seed=0).reset()["observation"]
    with torch.no_grad():
        before = encoder(obs)
        factor = rescale_latent(encoder, obs)
        after = encoder(obs)
    assert factor > 1  # a fresh encoder's latents barely vary
    torch.testing.assert_close(after, factor * before, rtol=1e-4, atol=1e-6)
    assert abs(float(after.std(0).mean()) - 1.0) < 1e-4
    # the ratios of pairwise l1 distances, which is what a metric encoder learned, are kept
    d_before, d_after = torch.cdist(before, before, p=1), torch.cdist(after, after, p=1)
    torch.testing.assert_close(d_after, factor * d_before, rtol=1e-4, atol=1e-4)


def test_data_init_makes_the_fresh_q_encoder_vary_on_unseen_states():
    # encoder.data_init=true (init=none): init_from_data_ on 256 reset states of the run's env;
    # measured here on 256 other worlds, against the same encoder without it.
    from torchrl_simmetric.dqn.run import DQNRun, make_encoder

    group = dict(latent_dim=32, hidden_channels=[16, 16, 16, 32, 32], kernel_sizes=[1, 1, 1, 3, 3, 3])
    group["pool_after"] = [1, 1, 1, 2, 2, 1]
    settings = DQNSettings(
        env_kwargs=dict(grid_size=10, num_obstacles=5, min_goal_dist=5, max_steps=30), total_steps=1, seed=4
    )
    unseen = Nav2DEnv(**settings.env_kwargs, batch_size=(256,), seed=99).reset()["observation"]
    spreads = {}
    for data_init in (False, True):
        torch.manual_seed(0)
        encoder, _ = make_encoder(settings, DQNRun(init="none", encoder={**group, "data_init": data_init}))
        with torch.no_grad():
            spreads[data_init] = encoder(unseen).std(0)
    assert (spreads[True] > 0).all()
    assert 0.5 < float(spreads[True].median()) < 2.0
    assert float(spreads[True].median()) > 3 * float(spreads[False].median())


def test_a_fresh_q_encoder_follows_the_runs_seed_not_torchs_state():
    """init=none draws the same weights for the same seed whatever torch's generator held before,
    and other weights for another seed (the run's numbers repeat from its seed)."""
    from torchrl_simmetric.dqn.run import DQNRun, make_encoder

    group = dict(latent_dim=8, hidden_channels=[4, 4, 4, 8, 8], kernel_sizes=[1, 1, 1, 3, 3, 3])
    group["pool_after"] = [1, 1, 1, 2, 2, 1]

    def weights(seed: int, state: int) -> torch.Tensor:
        torch.manual_seed(state)
        settings = DQNSettings(env_kwargs=dict(EMPTY_6x6), total_steps=1, seed=seed)
        encoder, _ = make_encoder(settings, DQNRun(init="none", encoder=group))
        return torch.cat([p.detach().flatten() for p in encoder.parameters()])

    torch.testing.assert_close(weights(3, state=0), weights(3, state=1), rtol=0, atol=0)
    assert not torch.equal(weights(3, state=0), weights(4, state=0))


def test_greedy_success_rate_against_hand_computed_outcomes():
    env = Nav2DEnv(**EMPTY_8x8, batch_size=(64,))
    assert greedy_success_rate(lambda td: td.set("action", env.expert_action(td)), env, seed=3) == 1.0
    # Always moving row+1 reaches the goal exactly when it lies straight below the start.
    env.set_seed(3)
    td = env.reset()
    start, goal = td["achieved_goal"], td["desired_goal"]
    expected = ((start[:, 1] == goal[:, 1]) & (goal[:, 0] > start[:, 0])).float().mean().item()
    down = greedy_success_rate(lambda td: td.set("action", torch.zeros(64, dtype=torch.int64)), env, seed=3)
    assert down == expected


def _train_on_empty(grid: dict, total_steps: int, eps_steps: int, **overrides):
    torch.manual_seed(0)
    size = grid["grid_size"]
    encoder = CoordConvEncoder((3, size, size), latent_dim=64, hidden_channels=(32, 32, 32, 64, 64))
    settings = dict(
        env_kwargs=grid,
        total_steps=total_steps,
        num_envs=4,
        steps_per_batch=4,
        lr=1e-3,
        eps_steps=eps_steps,
        eval_every=500,
        warmup_steps=200,
        strategy="future",
        seed=0,
        autocast="auto",  # the recipe's default
    )
    return train_dqn_her(encoder, DQNSettings(**{**settings, **overrides}))


def _train_on_empty_6x6(**overrides):
    return _train_on_empty(EMPTY_6x6, total_steps=2000, eps_steps=500, **overrides)


@pytest.mark.slow
def test_dqn_her_from_scratch_solves_an_empty_8x8_grid():
    # The sanity check at full strength (slow tier): 8 x 8, 4,000 env steps, epsilon annealed over
    # 1,000; must be solved at the best and at the last greedy evaluation.
    out = _train_on_empty(EMPTY_8x8, total_steps=4000, eps_steps=1000)
    assert out["env_steps"] >= 4000
    assert out["best_eval_success_rate"] >= 0.9, out["history"]
    assert out["eval_success_rate"] >= 0.9, out["history"]


@pytest.mark.slow
def test_timings_split_the_network_passes_by_the_part_they_run_in():
    """What bench_dqn.py reads: every part is timed, the network's forward time is the sum of
    its shares inside collect / loss / evaluation, each share fits inside its part, and the
    parts fit inside the total."""
    torch.manual_seed(0)
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    clock = Stopwatch()
    out = train_dqn_her(
        encoder,
        DQNSettings(env_kwargs=EMPTY_8x8, total_steps=200, warmup_steps=100, eval_every=100, eval_episodes=4),
        clock=clock,
    )
    timings = clock.timings
    parts = ("collect", "buffer_write", "sample", "loss", "backward", "optimizer", "target_update", "evaluation")
    assert all(timings[p] > 0 for p in parts)
    shares = {p: timings.get(f"{p}/network_forward", 0.0) for p in ("collect", "loss", "evaluation")}
    assert all(shares[p] > 0 for p in shares)
    assert abs(sum(shares.values()) - timings["network_forward"]) < 1e-9
    assert all(shares[p] < timings[p] for p in shares)
    assert sum(timings[p] for p in parts) < timings["total"]
    # The warm-up snapshot: taken when the buffer first held 100 transitions of finished
    # episodes (so a few steps later), before any loss was timed.
    assert 100 <= timings["warmup"]["env_steps"] < 200 and "loss" not in timings["warmup"]
    assert out["env_steps"] == 200


@pytest.mark.slow
def test_the_released_loop_learns_from_the_first_transition():
    """One env, one update per env step, warmup_steps=0 with buffer.her_mode=stored: the first
    update comes after the very first env step (the released code's loop)."""
    torch.manual_seed(0)
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    clock = Stopwatch()
    settings = DQNSettings(
        env_kwargs=EMPTY_8x8,
        total_steps=60,
        warmup_steps=0,
        her_mode="stored",
        eps_schedule="exponential",
        eval_every=60,
        eval_episodes=4,
    )
    out = train_dqn_her(encoder, settings, clock=clock)
    assert clock.timings["warmup"]["env_steps"] == 1
    assert out["env_steps"] == 60 and torch.isfinite(torch.tensor(out["history"][-1]["loss"]))
    assert out["history"][-1]["epsilon"] == pytest.approx(0.2 + 0.7 * math.exp(-60 / 10_000), abs=1e-6)


@pytest.mark.slow
def test_dqn_her_with_stored_hindsight_copies_solves_an_empty_6x6_grid():
    # The released code's HER (one relabelled copy per episode) and epsilon schedule, learning
    # from the first transition: an empty 6 x 6 grid, 2,000 env steps.
    out = _train_on_empty_6x6(her_mode="stored", eps_schedule="exponential", warmup_steps=0)
    assert out["best_eval_success_rate"] >= 0.9, out["history"]


def test_a_non_finite_loss_stops_the_run_naming_the_step():
    torch.manual_seed(0)
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    with torch.no_grad():
        next(encoder.parameters()).fill_(float("nan"))  # every latent NaN: the TD loss is NaN
    settings = DQNSettings(env_kwargs=EMPTY_8x8, total_steps=60, warmup_steps=16, eval_every=30, eval_episodes=2)
    with pytest.raises(FloatingPointError, match=r"the TD loss \(DQNLoss\) became NaN or inf by env step 30"):
        train_dqn_her(encoder, settings)
