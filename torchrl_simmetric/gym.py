"""Gymnasium access to the torch envs, without a second implementation of their dynamics.

``import torchrl_simmetric`` registers ``"torchrl_simmetric/Nav2D-v0"``. Without that import,
gymnasium's ``module:id`` form imports the package itself::

    import gymnasium
    env = gymnasium.make("torchrl_simmetric:torchrl_simmetric/Nav2D-v0", grid_size=8, num_obstacles=0)
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from torchrl_simmetric.envs.nav2d import Nav2DEnv

__all__ = ["Nav2DGymEnv", "register_gymnasium_envs", "NAV2D_ID"]

NAV2D_ID = "torchrl_simmetric/Nav2D-v0"


class Nav2DGymEnv(gymnasium.Env):
    """A single Nav2D world behind the gymnasium API (goal-conditioned, dict observations).

    The dynamics, layouts and expert are those of :class:`~torchrl_simmetric.envs.Nav2DEnv`
    (``batch_size=()``, on the CPU), which this class steps. Observations are dicts with
    ``"observation"`` (float32 ``[3, H, W]``; ``[4, H, W]`` with distractors), ``"achieved_goal"``
    and ``"desired_goal"`` (int64 ``[2]``), as gymnasium-robotics goal envs use; ``compute_reward`` follows that API
    too. The episode limit is the env's own ``max_steps``, reported as ``truncated``.

    Args:
        **kwargs: the :class:`Nav2DEnv` constructor arguments (``grid_size``, ``layout``, ...).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if "batch_size" in kwargs or "device" in kwargs:
            raise ValueError(
                "the gymnasium Nav2D env is one world on the CPU: drop batch_size/device, or use "
                "torchrl_simmetric.envs.Nav2DEnv directly for batched or GPU worlds."
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.render_mode = render_mode
        self.torch_env = Nav2DEnv(**kwargs)
        size = self.torch_env.grid_size
        cell = spaces.Box(0, size - 1, shape=(2,), dtype=np.int64)
        self.observation_space = spaces.Dict(
            observation=spaces.Box(-1.0, 1.0, shape=(self.torch_env.num_channels, size, size), dtype=np.float32),
            achieved_goal=cell,
            desired_goal=cell,
        )
        self.action_space = spaces.Discrete(Nav2DEnv.NUM_ACTIONS)
        self._td = None

    def _obs(self, td) -> dict[str, np.ndarray]:
        return {key: td.get(key).cpu().numpy() for key in ("observation", "achieved_goal", "desired_goal")}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.torch_env.set_seed(seed)
        self._td = self.torch_env.reset()
        return self._obs(self._td), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("step called before reset: call env.reset() first.")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {Nav2DEnv.NUM_ACTIONS}), got {action!r}.")
        self._td.set("action", torch.as_tensor(int(action), dtype=torch.int64))
        out = self.torch_env.step(self._td)
        nxt = out.get("next")
        self._td = nxt
        reward = float(nxt.get("reward").item())
        terminated = bool(nxt.get("terminated").item())
        truncated = bool(nxt.get("truncated").item())
        return self._obs(nxt), reward, terminated, truncated, {"is_success": terminated}

    def expert_action(self) -> int:
        """A shortest-path action from the current state."""
        if self._td is None:
            raise RuntimeError("expert_action called before reset: call env.reset() first.")
        return int(self.torch_env.expert_action(self._td).item())

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """0 where ``achieved_goal == desired_goal`` (last axis), else -1 (gymnasium-robotics API)."""
        reached = np.all(np.asarray(achieved_goal) == np.asarray(desired_goal), axis=-1)
        return reached.astype(np.float32) - 1.0

    def render(self):
        """RGB ``[H, W, 3]`` uint8: obstacles red, agent green, goal blue (as in the paper),
        distractors grey."""
        if self._td is None:
            return None
        grid = (self._td.get("observation").cpu().numpy() > 0).transpose(1, 2, 0)
        rgb = (grid[..., :3] * 255).astype(np.uint8)
        if grid.shape[-1] == 4:  # distractors in grey where nothing else is drawn
            rgb[grid[..., 3] & ~grid[..., :3].any(-1)] = 128
        return rgb


def register_gymnasium_envs() -> None:
    """Register the gymnasium ids (idempotent)."""
    if NAV2D_ID not in gymnasium.registry:
        gymnasium.register(NAV2D_ID, entry_point=Nav2DGymEnv, disable_env_checker=False)
