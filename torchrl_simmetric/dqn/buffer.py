"""The DQN loop's glue around :class:`~torchrl_simmetric.data.her.GoalReplayBuffer`: building
it for the env, writing the collector's batches as whole episodes, and drawing minibatches."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage
from torchrl.envs import EnvBase

from torchrl_simmetric.data.her import GoalReplayBuffer
from torchrl_simmetric.dqn.clock import NO_CLOCK
from torchrl_simmetric.dqn.settings import DQNSettings

__all__ = ["DRAW_AHEAD", "EpisodeReplay", "make_buffer"]

#: Minibatches drawn from the buffer per call (see :class:`EpisodeReplay`).
DRAW_AHEAD = 16


def make_buffer(env: EnvBase, settings: DQNSettings) -> GoalReplayBuffer:
    """The HER buffer for ``env``'s transitions (it checks ``settings.strategy``)."""
    return GoalReplayBuffer(
        LazyTensorStorage(settings.capacity),
        env_name=settings.env_name,
        env_kwargs=env.constructor_kwargs,
        strategy=settings.strategy,
        her_ratio=settings.her_ratio,
        mode=settings.her_mode,
        device=settings.device,
    )


class EpisodeReplay:
    """Writes collector batches into ``buffer`` (each episode whole, when it ends) and hands out
    minibatches of ``batch_size``.

    Minibatches are drawn :data:`DRAW_AHEAD` at a time (one buffer call pays the relabelling
    and rendering once) and kept until the buffer changes. The buffer only changes when an
    episode ends and is written whole, so a minibatch drawn ahead is distributed exactly like
    one drawn at its update; the ones left when an episode is written are dropped. A buffer
    that stores every transition as it comes (``mode="stored"``) changes with every batch:
    then only the minibatches due before the next write are drawn (``next(due)``).

    Args:
        buffer: the HER buffer (:func:`make_buffer`).
        batch_size: rows per minibatch.
        clock: times the buffer's sampling as ``"sample"`` (:mod:`~torchrl_simmetric.dqn.clock`).
    """

    def __init__(self, buffer: GoalReplayBuffer, batch_size: int, clock=NO_CLOCK):
        self.buffer, self.batch_size, self.clock = buffer, int(batch_size), clock
        self._drawn: list[TensorDictBase] = []

    def __len__(self) -> int:
        return len(self.buffer)

    def write(self, batch: TensorDictBase) -> int:
        """Store the episodes of a collector batch that ended; returns the transitions written."""
        written = self.buffer.extend_episodes(batch)
        if written:
            self._drawn.clear()
        return written

    def next(self, due: int = DRAW_AHEAD) -> TensorDictBase:
        """The next minibatch: relabelled, rendered, on the buffer's device. ``due``: the
        updates still owed before the next write, this one included (how many a buffer that
        changes with every write draws at once)."""
        if not self._drawn:
            ahead = DRAW_AHEAD if self.buffer.mode == "sample" else max(1, min(int(due), DRAW_AHEAD))
            with self.clock("sample"):
                drawn = self.buffer.sample(ahead * self.batch_size)
                # Shuffled: TorchRL relabels the leading her_ratio share of the rows.
                drawn = drawn[torch.randperm(drawn.shape[0], device=drawn.device)]
            self._drawn.extend(drawn.split(self.batch_size))
        return self._drawn.pop()
