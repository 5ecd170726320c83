"""The settings of the DQN + HER loop, as one typed value (``configs/dqn_her.yaml`` reaches it
through :func:`torchrl_simmetric.config.dqn_settings_from_config`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_simmetric.utils import check_int

__all__ = ["DQNSettings"]


@dataclass(kw_only=True)
class DQNSettings:
    """What :func:`~torchrl_simmetric.dqn.train_dqn_her` trains with (paper Sec. 5.3, appendix A.3).

    The numbers are bounded here, when the settings are made (before any work); what a part
    knows best is checked by that part (the env's name by
    :func:`~torchrl_simmetric.dqn.loop.make_env`, the HER strategy and mode by
    :class:`~torchrl_simmetric.data.her.GoalReplayBuffer`, the epsilons by
    :func:`~torchrl_simmetric.dqn.exploration.make_egreedy`, ``autocast`` by
    :class:`~torchrl_simmetric.dqn.QNetwork`).

    Examples:
        >>> settings = DQNSettings(env_kwargs={"grid_size": 8, "num_obstacles": 0}, total_steps=2_000)
        >>> settings.batch_size, settings.strategy
        (32, 'final')
    """

    env_kwargs: dict  # the env's constructor arguments (configs/env/<env>.yaml, less name)
    total_steps: int  # env steps
    env_name: str = "nav2d"  # a key of data.dataset.CODECS: nav2d | point_mass
    num_envs: int = 1  # worlds stepped at once (1 reproduces the paper)
    steps_per_batch: int = 1  # collector steps per batch (frames per batch = num_envs x this)
    updates_per_step: float = 1.0  # gradient updates per env step
    batch_size: int = 32  # paper: 32
    lr: float = 1e-4  # paper: 1e-4 (Adam)
    gamma: float = 0.99  # paper: 0.99
    tau: float = 0.005  # paper: 0.005 (SoftUpdate)
    eps_init: float = 0.9  # paper: epsilon 0.9 -> 0.2 linearly over the first 10,000 steps
    eps_end: float = 0.2  # the epsilon it ends at (paper: 0.2)
    eps_steps: int = 10_000  # linear: steps to reach eps_end; exponential: the decay's scale
    eps_schedule: str = "linear"  # paper: linear | exponential (released code: 0.2 + 0.7 exp(-t / 10,000))
    capacity: int = 1_000_000  # replay buffer transitions
    strategy: str = "final"  # HER goal: final (the paper's code) | future | episode | random
    her_ratio: float = 0.8  # share of each minibatch relabelled (her_mode=sample)
    # sample: relabel her_ratio of each minibatch | stored: one relabelled copy of each episode (released code)
    her_mode: str = "sample"
    warmup_steps: int = 256  # transitions stored before the first update (0: from the first one stored)
    eval_every: int = 1000  # env steps between greedy evaluations (0: only at the end; the recipe's default: 5_000)
    eval_episodes: int = 50  # fixed, seeded evaluation episodes
    seed: int = 0
    device: str | torch.device = "cpu"
    # The encoder's precision (the Q head stays fp32): "auto" (bf16 where the device runs it
    # natively, fp32 elsewhere: precision.resolve_autocast), "bf16", "fp16", or "none" / None.
    autocast: str | None = None

    def __post_init__(self) -> None:
        positive = {
            "total_steps": self.total_steps,
            "collector.num_envs": self.num_envs,
            "collector.steps_per_batch": self.steps_per_batch,
            "batch_size": self.batch_size,
            "buffer.capacity": self.capacity,
            "eval.episodes": self.eval_episodes,
        }
        for name, value in positive.items():
            check_int(name, value, minimum=1)
        check_int("warmup_steps", self.warmup_steps, minimum=0)
        check_int("eval.every", self.eval_every, minimum=0)
        check_int("seed", self.seed, minimum=0)
        if self.capacity < self.batch_size:
            raise ValueError(
                f"buffer.capacity ({self.capacity}) must hold at least one batch (batch_size={self.batch_size})."
            )
        if self.warmup_steps > self.capacity:
            raise ValueError(
                f"warmup_steps ({self.warmup_steps}) exceeds buffer.capacity ({self.capacity}): no update would run."
            )
        if not 0.0 < float(self.gamma) <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1], got {self.gamma} (the paper: 0.99).")
        if not 0.0 < float(self.tau) <= 1.0:
            raise ValueError(f"tau must lie in (0, 1], got {self.tau} (the paper: 0.005).")
        if not float(self.lr) > 0.0:
            raise ValueError(f"lr must be > 0, got {self.lr} (the paper: 1e-4).")
        if not float(self.updates_per_step) > 0.0:
            raise ValueError(f"updates_per_step must be > 0, got {self.updates_per_step} (the paper: 1).")
        layout = (self.env_kwargs or {}).get("layout", "random")
        if layout == "corridor":
            raise ValueError(
                "env.layout=corridor is the fixed corridor of the Fig. 4 analysis (the same world every episode), "
                "not a task to learn: train on env.layout=random."
            )
