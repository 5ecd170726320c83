"""Epsilon-greedy exploration for the DQN loop: TorchRL's ``EGreedyModule`` with the paper's
linear schedule, or the exponential one of the authors' released code."""

from __future__ import annotations

import math

import torch
from torchrl.data import TensorSpec
from torchrl.modules import EGreedyModule

__all__ = ["EPS_SCHEDULES", "ExponentialEGreedyModule", "make_egreedy"]

#: ``exploration.schedule`` values: linear (the paper, A.3) | exponential (the released code).
EPS_SCHEDULES = ("linear", "exponential")


class ExponentialEGreedyModule(EGreedyModule):
    """Epsilon-greedy with ``eps(t) = eps_end + (eps_init - eps_end) * exp(-t / scale)`` after
    ``t`` env steps (the released code's schedule: 0.2 + 0.7 exp(-t / 10,000)); TorchRL's
    :class:`~torchrl.modules.EGreedyModule` anneals linearly instead.

    The step count is a buffer, so a checkpoint of the module (``state_dict``) resumes the
    schedule where it was.

    Args:
        spec: the action spec (as for ``EGreedyModule``).
        eps_init: epsilon before the first step.
        eps_end: the limit epsilon decays towards.
        scale: env steps over which ``eps - eps_end`` shrinks by a factor e.

    Examples:
        >>> from torchrl.data import Categorical
        >>> module = ExponentialEGreedyModule(Categorical(4), eps_init=0.9, eps_end=0.2, scale=10_000)
        >>> module.step(10_000)
        >>> round(float(module.eps), 4)  # 0.2 + 0.7 / e
        0.4575
    """

    def __init__(
        self,
        spec: TensorSpec,
        eps_init: float = 0.9,
        eps_end: float = 0.2,
        scale: int = 10_000,
        *,
        device: torch.device | str | None = None,
    ):
        super().__init__(
            spec, eps_init=float(eps_init), eps_end=float(eps_end), annealing_num_steps=int(scale), device=device
        )
        self.register_buffer("frames", torch.zeros((), dtype=torch.int64, device=device))

    def step(self, frames: int = 1) -> None:
        self.frames += int(frames)
        decay = math.exp(-int(self.frames) / self.annealing_num_steps)
        self.eps.copy_(self.eps_end + (self.eps_init - self.eps_end) * decay)


def make_egreedy(
    spec: TensorSpec,
    *,
    eps_init: float,
    eps_end: float,
    eps_steps: int,
    schedule: str = "linear",
    device: torch.device | str | None = None,
) -> EGreedyModule:
    """The exploration module of ``schedule``, checked: epsilons in [0, 1] and not rising,
    ``eps_steps >= 1``."""
    for name, value in (("eps_init", eps_init), ("eps_end", eps_end)):
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"exploration.{name} must lie in [0, 1], got {value} (the paper: 0.9 -> 0.2).")
    if float(eps_end) > float(eps_init):
        raise ValueError(f"exploration.eps_end ({eps_end}) must not exceed eps_init ({eps_init}): epsilon decays.")
    if isinstance(eps_steps, bool) or int(eps_steps) != eps_steps or int(eps_steps) < 1:
        raise ValueError(f"exploration.eps_steps must be a positive integer, got {eps_steps!r}.")
    if schedule == "linear":
        return EGreedyModule(
            spec, eps_init=float(eps_init), eps_end=float(eps_end), annealing_num_steps=int(eps_steps), device=device
        )
    if schedule == "exponential":
        return ExponentialEGreedyModule(spec, eps_init, eps_end, int(eps_steps), device=device)
    raise ValueError(f"exploration.schedule must be one of {', '.join(EPS_SCHEDULES)}, got {schedule!r}.")
