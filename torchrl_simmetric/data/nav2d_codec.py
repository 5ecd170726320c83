"""Compact on-disk encoding of Nav2D transitions, and the replay-buffer transform that decodes it.

A Nav2D observation is a function of (obstacle map, agent cell, goal cell), and the offline
datasets mask the goal. So a transition is stored as small integers (agent cells before and
after, goal cell, action, reward, flags) plus the index of its episode, and each episode's
obstacle map is stored once. Sampling renders the paper's float32 images on the fly.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Transform

from torchrl_simmetric.envs.grid import render_observation
from torchrl_simmetric.envs.nav2d import Nav2DEnv

__all__ = ["Nav2DCodec", "Nav2DDecoder"]


def _cell_dtype(grid_size: int) -> torch.dtype:
    return torch.int8 if grid_size <= 127 else torch.int16


class Nav2DCodec:
    """Turns collector batches of :class:`Nav2DEnv` into compact records and back."""

    env_name = "nav2d"
    env_class = Nav2DEnv

    def __init__(self, env_kwargs: dict):
        self.env_kwargs = dict(env_kwargs)
        self.grid_size = int(env_kwargs.get("grid_size", 20))
        self.cell_dtype = _cell_dtype(self.grid_size)

    def make_env(self, **kwargs) -> Nav2DEnv:
        return Nav2DEnv(**{**self.env_kwargs, **kwargs})

    def episode_record(self, frames: TensorDictBase) -> TensorDict:
        """Per-episode data (the obstacle map) from the first frame of each episode."""
        obstacles = frames.get("observation")[..., 0, :, :] > 0
        return TensorDict({"obstacles": obstacles}, batch_size=frames.batch_size)

    def transition_record(self, frames: TensorDictBase, episode: torch.Tensor) -> TensorDict:
        """The compact record of flat collector frames ``[F]`` (goal not rendered, only kept as
        a cell for analysis)."""
        cell = self.cell_dtype
        nxt = frames.get("next")
        return TensorDict(
            {
                "episode": episode.to(torch.int32),
                "action": frames.get("action").to(torch.int8),
                "achieved_goal": frames.get("achieved_goal").to(cell),
                "desired_goal": frames.get("desired_goal").to(cell),
                ("next", "achieved_goal"): nxt.get("achieved_goal").to(cell),
                ("next", "reward"): nxt.get("reward").to(torch.int8),
                ("next", "done"): nxt.get("done"),
                ("next", "terminated"): nxt.get("terminated"),
                ("next", "truncated"): nxt.get("truncated"),
            },
            batch_size=frames.batch_size,
        )

    def decoder(self, episodes: TensorDictBase, device: torch.device | str | None = None) -> "Nav2DDecoder":
        return Nav2DDecoder(episodes.get("obstacles"), device=device)


class Nav2DDecoder(Transform):
    """Replay-buffer transform: compact Nav2D records -> the paper's observations.

    Renders ``"observation"`` and ``("next", "observation")`` as float32 ``[B, 3, H, W]`` in
    {-1, 1} from the obstacle map and the stored agent cells, the goal channel either masked
    (-1, the offline datasets) or drawn at ``"desired_goal"`` (hindsight replay, where the goal
    may have been relabelled). Casts the action and cells to int64 and the reward to float32,
    as the env emits them, and moves the batch to ``device``.

    Args:
        obstacles: bool ``[E, H, W]`` obstacle map of every episode (a memory-mapped tensor,
            indexed by the records' ``"episode"``, so only the sampled episodes are read), or
            None when every record carries its own ``"obstacles"``.

    Keyword Args:
        show_goal: render the goal channel from ``"desired_goal"`` instead of masking it.
        device: where sampled batches go (default: CPU).
    """

    def __init__(
        self,
        obstacles: torch.Tensor | None = None,
        *,
        show_goal: bool = False,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        self.obstacles = obstacles
        self.show_goal = show_goal
        self.out_device = torch.device(device) if device is not None else torch.device("cpu")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        dev = self.out_device
        episode = tensordict.get("episode").long()
        shape = episode.shape
        if self.obstacles is None:
            obstacles = tensordict.get("obstacles").reshape(-1, *tensordict.get("obstacles").shape[-2:]).to(dev)
        else:
            obstacles = self.obstacles[episode.reshape(-1)].to(dev)
        agent = tensordict.get("achieved_goal").reshape(-1, 2).to(dev, torch.int64)
        nxt_agent = tensordict.get(("next", "achieved_goal")).reshape(-1, 2).to(dev, torch.int64)
        goal = tensordict.get("desired_goal").to(dev, torch.int64)
        shown = goal.reshape(-1, 2) if self.show_goal else None
        obs = render_observation(obstacles, agent, shown)
        nxt_obs = render_observation(obstacles, nxt_agent, shown)
        nxt = tensordict.get("next")
        out = TensorDict(
            {
                "episode": episode.to(dev),
                "observation": obs.reshape(*shape, *obs.shape[1:]),
                "action": tensordict.get("action").to(dev, torch.int64),
                "achieved_goal": agent.reshape(*shape, 2),
                "desired_goal": goal,
                ("next", "observation"): nxt_obs.reshape(*shape, *obs.shape[1:]),
                ("next", "achieved_goal"): nxt_agent.reshape(*shape, 2),
                ("next", "desired_goal"): goal.clone(),
                ("next", "reward"): nxt.get("reward").to(dev, torch.float32),
                ("next", "done"): nxt.get("done").to(dev),
                ("next", "terminated"): nxt.get("terminated").to(dev),
                ("next", "truncated"): nxt.get("truncated").to(dev),
            },
            batch_size=shape,
            device=dev,
        )
        for key in ("index",):  # sampler bookkeeping that TorchRL may have added
            if key in tensordict.keys():
                out.set(key, tensordict.get(key))
        return out

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)
