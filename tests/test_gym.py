import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import torchrl_simmetric  # noqa: F401  (registers the ids)
from torchrl_simmetric.envs import Nav2DEnv


def test_make_and_check_env():
    env = gymnasium.make("torchrl_simmetric/Nav2D-v0", grid_size=8, num_obstacles=3, min_goal_dist=4)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (3, 8, 8) and obs["observation"].dtype == np.float32
    assert env.action_space.n == 4


@pytest.mark.slow
def test_module_id_form_imports_the_package_in_a_fresh_interpreter():
    code = (
        "import gymnasium\n"
        "env = gymnasium.make('torchrl_simmetric:torchrl_simmetric/Nav2D-v0')\n"
        "print(env.reset(seed=0)[0]['observation'].shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "(3, 20, 20)" in out.stdout


def test_same_dynamics_as_the_torch_env():
    gym_env = gymnasium.make("torchrl_simmetric/Nav2D-v0")
    torch_env = Nav2DEnv(seed=3)
    obs, _ = gym_env.reset(seed=3)
    td = torch_env.reset()
    assert np.array_equal(obs["observation"], td["observation"].numpy())
    rng = np.random.default_rng(0)
    for _ in range(60):
        action = int(rng.integers(4))
        obs, reward, terminated, truncated, _ = gym_env.step(action)
        td = torch_env.step(td.set("action", torch.tensor(action)))["next"]
        assert np.array_equal(obs["observation"], td["observation"].numpy())
        assert reward == float(td["reward"]) and terminated == bool(td["terminated"])
        if terminated or truncated:
            break


@pytest.mark.slow
def test_expert_solves_gym_episodes_and_errors_are_clear():
    env = gymnasium.make("torchrl_simmetric/Nav2D-v0").unwrapped
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(0)
    successes = 0
    for seed in range(10):
        env.reset(seed=seed)
        for _ in range(50):
            _, reward, terminated, truncated, info = env.step(env.expert_action())
            if terminated or truncated:
                break
        successes += int(info["is_success"])
    assert successes == 10
    with pytest.raises(ValueError, match=r"action must be an int in \[0, 4\)"):
        env.step(7)
    assert env.compute_reward(np.array([[1, 2]]), np.array([[1, 2]])).tolist() == [0.0]
    with pytest.raises(ValueError, match="batch_size/device"):
        gymnasium.make("torchrl_simmetric/Nav2D-v0", batch_size=(4,))
