"""The library on envs this project did not write: make_q_actor + DQNLoss on a stock TorchRL
GymEnv, and the CartPole example script run end to end."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Categorical, OneHot
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, SoftUpdate

from torchrl_simmetric.dqn import make_q_actor
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.modules import CoordConvEncoder, MLPEncoder

ROOT = Path(__file__).resolve().parents[1]

gymnasium = pytest.importorskip("gymnasium")
from torchrl.envs import GymEnv, RenameTransform, TransformedEnv  # noqa: E402


def test_q_actor_on_a_stock_gym_env_acts_one_hot_and_trains_with_dqn_loss():
    env = GymEnv("CartPole-v1")
    env.set_seed(0)
    torch.manual_seed(0)
    actor = make_q_actor(env, MLPEncoder(env.observation_spec["observation"].shape[-1], latent_dim=16, hidden=(32,)))
    assert isinstance(actor.spec["action"], OneHot) and actor.spec["action"] == env.action_spec
    policy = TensorDictSequential(actor, EGreedyModule(env.action_spec, eps_init=0.5, eps_end=0.5))
    collector = Collector(env, policy, frames_per_batch=64, total_frames=64, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    action = batch["action"]
    assert action.shape == (64, 2) and action.dtype == torch.int64
    assert env.action_spec.is_in(action[0]) and bool((action.sum(-1) == 1).all())
    assert bool((action.argmax(-1) == 0).any() and (action.argmax(-1) == 1).any())  # both actions taken

    loss = DQNLoss(actor, loss_function="l2", delay_value=True, action_space=env.action_spec)
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=0.05)
    out = loss(batch)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    head = actor.module[0].module.head
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in head.parameters())
    before = loss.target_value_network_params.clone()
    torch.optim.SGD(loss.parameters(), lr=0.1).step()
    updater.step()
    changed = (before != loss.target_value_network_params).any()
    assert bool(changed), "SoftUpdate did not move the target Q-network"


def test_q_actor_keeps_categorical_actions_and_reads_in_keys():
    # This project's Nav2D: Categorical spec, int64 index actions (the DQN + HER recipe's case).
    nav = Nav2DEnv(grid_size=8, num_obstacles=0, min_goal_dist=4, batch_size=(4,), seed=0)
    actor = make_q_actor(
        nav, CoordConvEncoder((3, 8, 8), latent_dim=8, hidden_channels=(8,), kernel_sizes=(3, 3), pool_after=(1, 1))
    )
    assert isinstance(actor.spec["action"], Categorical)
    td = actor(nav.reset())
    assert td["action"].shape == (4,) and td["action"].dtype == torch.int64
    nav.step(td)
    # A renamed observation entry, and an encoder without latent_dim (probed once on the spec).
    env = TransformedEnv(GymEnv("CartPole-v1"), RenameTransform(["observation"], ["state"]))
    encoder = torch.nn.Sequential(torch.nn.Linear(4, 12), torch.nn.ReLU())
    actor = make_q_actor(env, encoder, in_keys=["state"])
    assert actor.in_keys == ["state"] and actor.module[0].module.head[0].in_features == 12
    assert env.action_spec.is_in(actor(env.reset())["action"])


def test_q_actor_refuses_a_continuous_action_spec_with_the_fix():
    with pytest.raises(ValueError, match="one discrete action.*BoundedContinuous.*ActionDiscretizer"):
        make_q_actor(GymEnv("Pendulum-v1"), MLPEncoder(3))


@pytest.mark.slow
def test_cartpole_example_runs_and_learns_inverse_dynamics():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "cartpole.py"), "--quick"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    accuracy = re.search(r"inverse-dynamics accuracy \(held out[^)]*\): ([0-9.]+)", proc.stdout)
    assert accuracy, proc.stdout
    # Chance is 0.5; (x, x') determines CartPole's push direction (1.000 on seeds 0-2 in --quick).
    assert float(accuracy.group(1)) > 0.9, proc.stdout
    assert re.search(r"metric loss \(held out.*-> [0-9.]+ trained", proc.stdout), proc.stdout
    assert re.search(r"greedy return [0-9.]+ before -> [0-9.]+ after", proc.stdout), proc.stdout
