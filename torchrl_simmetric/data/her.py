"""Hindsight experience replay for batched goal-reaching envs, on TorchRL's ``HERReplayBuffer``.

TorchRL's buffer finds episodes as contiguous runs of storage between done flags, takes the
new goal from the ``achieved_goal`` of a transition, and recomputes only the reward. Three
things go wrong with a batched collector and a goal drawn in the observation:

1. transitions of several envs interleave in storage, so a "same-episode" goal can come from
   another env's episode;
2. a transition that reaches its relabelled goal keeps ``terminated=False`` and goes on
   bootstrapping;
3. the goal drawn in the image stays the old one.

:class:`GoalReplayBuffer` fixes each: finished episodes are written whole (so each episode
is contiguous and TorchRL's own episode logic is right), the new goal is the *next*
achieved goal of the source transition (the position the agent reached, as HER defines it),
``terminated`` / ``done`` are recomputed with the reward, and the observations are rendered at
sample time from the (relabelled) ``desired_goal``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import HERReplayBuffer
from torchrl.data.replay_buffers.her import HindsightStrategy

from torchrl_simmetric.data.dataset import CODECS
from torchrl_simmetric.data.nav2d_codec import goal_reached, sparse_goal_reward
from torchrl_simmetric.data.point_mass_codec import WithinRadius as WithinRadius

__all__ = ["GoalReplayBuffer", "goal_reached", "sparse_goal_reward", "HER_MODES", "HER_STRATEGIES"]

HER_STRATEGIES = tuple(s.value for s in HindsightStrategy)
#: When goals are relabelled: ``sample`` (a share of every minibatch, at sample time) |
#: ``stored`` (one relabelled copy of each finished episode, written beside it: the released code).
HER_MODES = ("sample", "stored")


class GoalReplayBuffer(HERReplayBuffer):
    """HER replay buffer fed by a (batched) TorchRL collector.

    Write collector batches with :meth:`extend_episodes`: each env's transitions wait until
    its episode ends and are then written as one contiguous block. Sampling relabels a
    fraction ``her_ratio`` of the batch with a goal reached later in the same episode
    (``strategy="future"``) or at its end (``"final"``, the paper's code), recomputes
    reward, ``terminated`` and ``done`` of the relabelled transitions (the others keep the
    env's own), and renders the observations with the goal they now carry.

    Records are stored compactly (the dataset codec's record plus each transition's obstacle
    map: about 420 bytes for a 20x20 Nav2D grid instead of 9.6 KB of float images). Each
    record carries its episode's id: the collector's ``("collector", "traj_ids")`` where it
    tracks them, otherwise the buffer's own count of the episodes written (relabelling finds
    episodes from the done flags and needs neither).

    Args:
        storage: a TorchRL 1-D storage, e.g. ``LazyTensorStorage(1_000_000)``.

    Keyword Args:
        grid_size: of the env whose transitions are stored (a shorthand for
            ``env_kwargs["grid_size"]``).
        env_name: a key of :data:`~torchrl_simmetric.data.dataset.CODECS`: ``"nav2d"`` (default)
            or ``"point_mass"``. Its codec does what is env-specific: the records
            (``transition_record``, ``episode_record``), the goal test and reward
            (``goal_reached``, ``goal_reward``) and the rendering (``decoder``).
        env_kwargs: the env's constructor arguments (the point mass's rendering and goal radius).
        strategy: ``"future"`` (default), ``"final"``, ``"episode"`` or ``"random"``.
        her_ratio: share of each batch that is relabelled (default 0.8).
        mode: ``"sample"`` (default): relabel ``her_ratio`` of each minibatch at sample time, by
            ``strategy``. ``"stored"``: as the authors' released code, every transition is
            written as it comes, and when an episode ends one relabelled copy of it is written
            too: its goal is the episode's final cell (``("next", "achieved_goal")`` of its last
            transition), and it stops at the first transition that reaches that cell (nothing
            when the episode starts there). Minibatches are then plain uniform samples
            (``strategy`` and ``her_ratio`` unused), so at most half the stored transitions are
            relabelled ones, and the first update may come after the first transition.
        batch_size: default sample size.
        device: where sampled batches are rendered.
        reward_fn: reward of a relabelled transition, called on the stored records (Nav2D:
            int cells; point mass: int16 positions in 1/512 cell, see
            :data:`~torchrl_simmetric.data.point_mass_codec.POSITION_SCALE`); by default the
            sparse reward of the env (0 on reaching the goal, else -1).
    """

    def __init__(
        self,
        storage,
        *,
        grid_size: int | None = None,
        env_name: str = "nav2d",
        env_kwargs: dict | None = None,
        strategy: str = "future",
        her_ratio: float = 0.8,
        mode: str = "sample",
        batch_size: int | None = None,
        device: str | torch.device | None = None,
        reward_fn=None,
    ):
        if mode not in HER_MODES:
            raise ValueError(
                f"unknown HER mode {mode!r}: choose one of {list(HER_MODES)} (sample: relabel at sample time; "
                "stored: one relabelled copy of each episode, as the released code)."
            )
        if not 0.0 <= float(her_ratio) <= 1.0:
            raise ValueError(f"her_ratio must lie in [0, 1], got {her_ratio} (the share of a minibatch relabelled).")
        if str(strategy) not in HER_STRATEGIES:
            raise ValueError(
                f"unknown HER strategy {strategy!r}: choose one of {list(HER_STRATEGIES)} "
                "(the paper's code relabels with the episode's final position: 'final')."
            )
        if env_name not in CODECS:
            raise ValueError(f"GoalReplayBuffer supports env_name {' or '.join(CODECS)}, got {env_name!r}.")
        env_kwargs = dict(env_kwargs or {})
        if grid_size is not None:
            env_kwargs["grid_size"] = grid_size
        # What is env-specific (the record, the goal test, the rendering) is the codec's.
        self.codec = CODECS[env_name](env_kwargs)
        self.goal_fn, default_reward = self.codec.goal_reached, self.codec.goal_reward
        super().__init__(
            reward_fn=reward_fn if reward_fn is not None else default_reward,
            her_ratio=float(her_ratio) if mode == "sample" else 0.0,
            strategy=strategy,
            achieved_goal_key=("next", "achieved_goal"),
            storage=storage,
            batch_size=batch_size,
        )
        # Not a buffer transform: TorchRL applies those before the relabelling, and the image
        # must show the relabelled goal.
        self.decoder = self.codec.decoder(None, device=device, show_goal=True)
        self.env_name = env_name
        self.mode = mode
        self._pending: dict[int, list[TensorDictBase]] = {}
        self._episodes_written = 0  # numbers the episodes of collectors that track no traj ids

    def extend_episodes(self, batch: TensorDictBase) -> int:
        """Store the finished episodes of a collector batch ``[N, T]`` (or ``[T]``).

        Transitions of episodes still running are kept aside (as views of the batch) and
        written when they end; each episode is encoded into compact records once, when it is
        written. Returns the number of transitions written.
        """
        if batch.ndim == 1:
            batch = batch.unsqueeze(0)
        done = batch.get(("next", "done")).reshape(batch.shape)
        if self.mode == "stored":
            return self._extend_stored(batch, done)
        self._check_not_refilled(done)
        written = 0
        for env in range(batch.shape[0]):
            ends = done[env].nonzero().flatten().tolist()
            start = 0
            for end in ends:
                episode = self._pending.pop(env, []) + [batch[env, start : end + 1]]
                frames = torch.cat(episode) if len(episode) > 1 else episode[0]
                self.extend(self._records(frames))
                written += frames.shape[0]
                start = end + 1
            if start < batch.shape[1]:
                self._pending.setdefault(env, []).append(batch[env, start:])
        return written

    def _extend_stored(self, batch: TensorDictBase, done: torch.Tensor) -> int:
        """``mode="stored"``: write every transition now; for each episode that ended, its
        hindsight copy (:meth:`hindsight_copy`). The records of running episodes are kept aside
        (encoded, so a refilled collector batch cannot change them) until they end."""
        written = 0
        for env in range(batch.shape[0]):
            records = self._records(batch[env])
            self.extend(records)
            written += records.shape[0]
            start = 0
            for end in done[env].nonzero().flatten().tolist():
                parts = self._pending.pop(env, []) + [records[start : end + 1]]
                copy = self.hindsight_copy(torch.cat(parts) if len(parts) > 1 else parts[0])
                if copy is not None:
                    self.extend(copy)
                    written += copy.shape[0]
                start = end + 1
            if start < records.shape[0]:
                self._pending.setdefault(env, []).append(records[start:])
        return written

    def hindsight_copy(self, episode: TensorDictBase) -> TensorDictBase | None:
        """The released code's relabelled copy of one episode's records ``[T]``: the goal set to
        the final cell reached, reward, ``terminated`` and ``done`` recomputed, cut after the
        first transition that reaches it; ``None`` if the episode starts on that cell."""
        final = episode.get(("next", "achieved_goal"))[-1]
        if "achieved_goal" in episode.keys() and bool((episode.get("achieved_goal")[0] == final).all()):
            return None
        copy = episode.clone()
        copy.set("desired_goal", final.expand_as(copy.get("desired_goal")).clone())
        reached = self.goal_fn(copy).reshape(-1)
        copy = copy[: int(reached.to(torch.int8).argmax()) + 1]  # the last row reaches it, if none before
        reached = self.goal_fn(copy)
        copy.set(("next", "reward"), self.reward_fn(copy).to(copy.get(("next", "reward")).dtype))
        copy.set(("next", "terminated"), reached)
        copy.set(("next", "done"), reached | copy.get(("next", "truncated")))
        return copy

    def _check_not_refilled(self, done: torch.Tensor) -> None:
        """Refuse a batch that lives in the memory of transitions still kept aside.

        Those are views of earlier batches, which TorchRL's collectors allocate afresh every
        iteration; a collector that refills one buffer (``return_same_td=True``) has already
        overwritten them by the time its next batch arrives.
        """
        storage = done.untyped_storage().data_ptr()
        # A collector that refills one tensordict puts every batch in the same memory, so the
        # latest part kept for each env is the one to compare with.
        for parts in self._pending.values():
            if parts[-1].get(("next", "done")).untyped_storage().data_ptr() == storage:
                raise ValueError(
                    "extend_episodes got a batch in the memory of an earlier one (a collector with "
                    "return_same_td=True refills one tensordict): pass batch.clone() instead."
                )

    def _records(self, batch: TensorDictBase) -> TensorDictBase:
        flat = batch.reshape(-1)
        episode = flat.get(("collector", "traj_ids"), None)
        if episode is None:  # a collector with track_traj_ids=False: number the episodes here
            episode = torch.full(flat.shape, self._episodes_written, dtype=torch.int64)
        self._episodes_written += 1
        record = self.codec.transition_record(flat, episode)
        record.update(self.codec.episode_record(flat))  # each record carries its obstacle map
        return record.reshape(batch.shape)

    def state_dict(self) -> dict:
        """The stored episodes (only the filled part of the storage), the writer's cursor and
        TorchRL's own buffer state. Episodes still running are not included: a resumed run
        restarts its envs, so they could never be completed."""
        n = len(self)
        if n == self._storage.max_size:  # wrapped ring: TorchRL's full state keeps the cursor
            return {"full": super().state_dict(), "episodes_written": self._episodes_written}
        return {
            "records": self._storage[:n].clone() if n else None,
            "writer": self._writer.state_dict(),
            "episodes_written": self._episodes_written,
        }

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore :meth:`state_dict` into an empty buffer with the same capacity."""
        if len(self):
            raise RuntimeError("load_state_dict needs an empty GoalReplayBuffer.")
        self._pending.clear()
        self._episodes_written = state_dict.get("episodes_written", 0)
        if "full" in state_dict:
            super().load_state_dict(state_dict["full"])
            return
        if state_dict["records"] is not None:
            self.extend(state_dict["records"])
        self._writer.load_state_dict(state_dict["writer"])

    def _sample(self, batch_size: int):
        if self.mode == "stored":  # relabelled when stored: a plain uniform sample
            data, info = super(HERReplayBuffer, self)._sample(batch_size)
            return self.decoder(data), info
        data, info = super()._sample(batch_size)
        # TorchRL recomputed the reward of the relabelled rows; the episode end follows the
        # goal too: a transition that reaches its (new) goal must stop bootstrapping.
        # TorchRL relabels the first int(n * her_ratio) rows; the others keep the env's own flags.
        relabelled = data[: int(data.shape[0] * self.her_ratio)]
        reached = self.goal_fn(relabelled)
        with data.unlock_():
            relabelled.set_(("next", "terminated"), reached)
            relabelled.set_(("next", "done"), reached | relabelled.get(("next", "truncated")))
            relabelled.set_(("next", "reward"), self.reward_fn(relabelled).to(relabelled.get(("next", "reward")).dtype))
        return self.decoder(data), info
