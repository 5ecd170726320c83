"""What the DQN loop reports: the greedy success rate on fixed worlds, and the success and
return of the latest training episodes."""

from __future__ import annotations

from collections import deque

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.modules import QValueActor

__all__ = ["TrainingEpisodes", "greedy_success_rate"]


@torch.no_grad()
def greedy_success_rate(actor: QValueActor, env: EnvBase, seed: int) -> float:
    """Share of the env's worlds whose first episode, played greedily, reaches the goal.
    The env is reseeded, so the same worlds are evaluated every time."""
    env.set_seed(seed)
    td = env.reset()
    finished = torch.zeros(env.batch_size, dtype=torch.bool, device=env.device)
    success = torch.zeros_like(finished)
    for _ in range(env.max_steps):
        td = env.step(actor(td))["next"]
        terminated = td.get("terminated").squeeze(-1)
        success |= terminated & ~finished
        finished |= td.get("done").squeeze(-1)
        if bool(finished.all()):
            break
    return float(success.float().mean())


class TrainingEpisodes:
    """Success (``terminated``) and return of the last ``window`` training episodes that ended,
    from collector batches ``[num_envs * T]`` of ``num_envs`` envs.

    Only the finished episodes are kept (:meth:`state_dict`): a resumed run restarts its envs.

    Examples:
        >>> from tensordict import TensorDict
        >>> episodes = TrainingEpisodes(num_envs=1)
        >>> done = torch.tensor([[False], [True]])
        >>> batch = TensorDict({"next": {"done": done, "terminated": done, "reward": -(~done).float()}}, [2])
        >>> episodes.add(batch)
        >>> episodes.success_rate, episodes.mean_return
        (1.0, -1.0)
    """

    def __init__(self, num_envs: int, window: int = 100):
        self.num_envs = int(num_envs)
        self.success = deque(maxlen=window)
        self.returns = deque(maxlen=window)
        self._running = torch.zeros(self.num_envs)  # the returns of the episodes still running

    def add(self, batch: TensorDictBase) -> None:
        done = batch.get(("next", "done")).reshape(self.num_envs, -1).cpu()
        reward = batch.get(("next", "reward")).reshape(self.num_envs, -1).cpu()
        if not bool(done.any()):  # the common case: only the returns of running episodes grow
            self._running += reward.sum(1)
            return
        terminated = batch.get(("next", "terminated")).reshape(self.num_envs, -1)
        self.success.extend(terminated[done.to(terminated.device)].tolist())
        for t in range(done.shape[1]):
            self._running += reward[:, t]
            self.returns.extend(self._running[done[:, t]].tolist())
            self._running[done[:, t]] = 0.0

    @property
    def success_rate(self) -> float:
        return sum(self.success) / max(len(self.success), 1)

    @property
    def mean_return(self) -> float:
        return sum(self.returns) / max(len(self.returns), 1)

    def state_dict(self) -> dict:
        return {"recent": list(self.success), "returns": list(self.returns)}

    def load_state_dict(self, state: dict) -> None:
        self.success.extend(state["recent"])
        self.returns.extend(state["returns"])
