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

from torchrl_simmetric.envs.grid import (
    NUM_ACTIONS,
    bounce_step,
    l1_distance_map,
    move,
    moved_cells,
    neighbour_cells,
    render_observation,
)
from torchrl_simmetric.envs.nav2d import Nav2DEnv

__all__ = ["Nav2DCodec", "Nav2DDecoder", "PARTNER_KINDS", "goal_reached", "sparse_goal_reward"]

#: Partner states the decoder can draw for each sample (``partners=``): the same state with
#: one more obstacle on a random free cell (``obstacle``: every free cell equally likely;
#: ``obstacle_near``: L1 distance d from the agent with probability proportional to 1 / d, then
#: a free cell at that distance), or with the agent moved one cell by a random action (``move``).
PARTNER_KINDS = ("obstacle", "obstacle_near", "move")


def _cell_dtype(grid_size: int) -> torch.dtype:
    return torch.int8 if grid_size <= 127 else torch.int16


def goal_reached(tensordict: TensorDictBase) -> torch.Tensor:
    """bool ``[*B, 1]``: the transition ends on its desired goal (Nav2D: cells compared exactly)."""
    reached = tensordict.get(("next", "achieved_goal")) == tensordict.get("desired_goal")
    return reached.all(-1, keepdim=True)


def sparse_goal_reward(tensordict: TensorDictBase) -> torch.Tensor:
    """The Nav2D reward: 0 on reaching the goal, -1 otherwise (float32 ``[*B, 1]``)."""
    return goal_reached(tensordict).to(torch.float32) - 1.0


class Nav2DCodec:
    """Turns collector batches of :class:`Nav2DEnv` into compact records and back."""

    env_name = "nav2d"
    env_class = Nav2DEnv

    def __init__(self, env_kwargs: dict):
        self.env_kwargs = dict(env_kwargs)
        self.grid_size = int(env_kwargs.get("grid_size", 20))
        self.cell_dtype = _cell_dtype(self.grid_size)
        self.distractors = int(env_kwargs.get("distractors", 0))
        self.distractor_noise = float(env_kwargs.get("distractor_noise", 0.0))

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
        record = TensorDict(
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
        if self.distractors:  # 2 x k cells per record; the noise is drawn again when rendering
            record.set("distractors", frames.get("distractor_cells").to(cell))
            record.set(("next", "distractors"), nxt.get("distractor_cells").to(cell))
        return record

    def decoder(
        self, episodes: TensorDictBase | None, device: torch.device | str | None = None, **targets
    ) -> Nav2DDecoder:
        """The decoding transform; ``episodes=None`` when each record carries its ``"obstacles"``;
        ``targets``: ``show_goal``, ``successors``, ``walk_steps``, ``walk_groups``, ``partners``
        (see :class:`Nav2DDecoder`)."""
        obstacles = None if episodes is None else episodes.get("obstacles")
        return Nav2DDecoder(obstacles, device=device, distractor_noise=self.distractor_noise, **targets)

    def goal_reached(self, records: TensorDictBase) -> torch.Tensor:
        """The hindsight goal test on stored records: bool ``[*B, 1]``, see :func:`goal_reached`."""
        return goal_reached(records)

    def goal_reward(self, records: TensorDictBase) -> torch.Tensor:
        """The env's sparse reward on stored records: float32 ``[*B, 1]``, see :func:`sparse_goal_reward`."""
        return sparse_goal_reward(records)


class Nav2DDecoder(Transform):
    """Replay-buffer transform: compact Nav2D records -> the paper's observations.

    Renders ``"observation"`` and ``("next", "observation")`` as float32 ``[B, 3, H, W]`` in
    {-1, 1} from the obstacle map and the stored agent cells, the goal channel either masked
    (-1, the offline datasets) or drawn at ``"desired_goal"`` (hindsight replay, where the goal
    may have been relabelled). Casts the action and cells to int64 and the reward to float32,
    as the env emits them, and moves the batch to ``device``. Records of an env with
    distractors (``"distractors"`` and ``("next", "distractors")``, their cells) get the fourth
    channel too, with fresh ``distractor_noise``; the states derived from a record (successors,
    walks, partners) keep its distractors, which move on along a walk by a random walk shared
    like the walk's actions (a coupling: the same moves for every state of a pair).

    Args:
        obstacles: bool ``[E, H, W]`` obstacle map of every episode (a memory-mapped tensor,
            indexed by the records' ``"episode"``, so only the sampled episodes are read), or
            None when every record carries its own ``"obstacles"``.

    What the multi-step targets of :class:`~torchrl_simmetric.objectives.RecursiveMetricLoss`
    need is rendered from the same records (the dynamics are known: :func:`move`):

    * ``successors``: ``("successors", "observation")`` ``[B, 4, 3, H, W]``, the next
      observation of every action (``targets="successors"``);
    * ``walk_steps=n``: ``("walk", "observation")`` ``[B, n, 3, H, W]``, every state moved by
      a random action sequence shared by the whole batch, or by one of ``walk_groups``
      sequences (sample ``i`` walks sequence ``i mod walk_groups``; ``("walk", "action")``
      ``[B, n]``, ``targets="coupled_walk"``);
    * ``partners``: for each of :data:`PARTNER_KINDS`, a partner state per sample under
      ``("partners", kind)`` with its ``"observation"``, ``("next", "observation")`` (the
      sample's own action) and the successors / walk as above.

    Keyword Args:
        show_goal: render the goal channel from ``"desired_goal"`` instead of masking it.
        device: where sampled batches go (default: CPU).
        successors: render the successors of every action.
        walk_steps: length of the coupled random walk to render (0: none).
        walk_groups: how many random action sequences a batch's walks use.
        partners: kinds of partner states to draw.
        distractor_noise: per-cell probability that the distractor channel is on (the env's).
    """

    def __init__(
        self,
        obstacles: torch.Tensor | None = None,
        *,
        show_goal: bool = False,
        device: torch.device | str | None = None,
        successors: bool = False,
        walk_steps: int = 0,
        walk_groups: int = 1,
        partners=(),
        distractor_noise: float = 0.0,
    ):
        super().__init__()
        self.distractor_noise = float(distractor_noise)
        self.obstacles = obstacles
        self.show_goal = show_goal
        self.out_device = torch.device(device) if device is not None else torch.device("cpu")
        unknown = sorted(set(partners) - set(PARTNER_KINDS))
        if unknown:
            raise ValueError(f"unknown partner kinds {unknown}: Nav2D datasets draw {list(PARTNER_KINDS)}.")
        if int(walk_steps) < 0:
            raise ValueError(f"walk_steps must be >= 0, got {walk_steps}.")
        self.successors = bool(successors)
        if int(walk_groups) < 1:
            raise ValueError(f"walk_groups must be >= 1, got {walk_groups}.")
        self.walk_steps = int(walk_steps)
        self.walk_groups = int(walk_groups)
        self.partners = tuple(partners)

    def _render(self, obstacles, agent, goal, distractors):
        return render_observation(obstacles, agent, goal, distractors, self.distractor_noise)

    def _views(self, obstacles, agent, action, goal, walk_actions, distractors=None) -> dict:
        """Observation, next under ``action``, and (as enabled) successors and the walk;
        ``distractors``: None, or the distractor cells now and next, and the walk's
        directions ``[G, n, k]``."""
        now, nxt, walk_dirs = distractors if distractors is not None else (None, None, None)
        out = {"observation": self._render(obstacles, agent, goal, now)}
        out[("next", "observation")] = self._render(obstacles, move(obstacles, agent, action), goal, nxt)
        n = len(agent)
        if self.successors:
            cells = neighbour_cells(obstacles, agent)  # [N, 4, 2]
            frames = self._render(
                obstacles.repeat_interleave(NUM_ACTIONS, 0),
                cells.reshape(-1, 2),
                None if goal is None else goal.repeat_interleave(NUM_ACTIONS, 0),
                None if nxt is None else nxt.repeat_interleave(NUM_ACTIONS, 0),  # they move whatever the action
            )
            out[("successors", "observation")] = frames.reshape(n, NUM_ACTIONS, *frames.shape[1:])
        if walk_actions is not None:  # [G, n]: sample i walks sequence i mod G
            group = torch.arange(n, device=agent.device) % len(walk_actions)
            per_sample = walk_actions[group]  # [N, n]
            cell, frames, dist = agent, [], now
            for t in range(per_sample.shape[1]):
                cell = move(obstacles, cell, per_sample[:, t])
                if dist is not None:
                    dist = bounce_step(dist, walk_dirs[group, t], obstacles.shape[-1])
                frames.append(self._render(obstacles, cell, goal, dist))
            out[("walk", "observation")] = torch.stack(frames, 1)
            out[("walk", "action")] = per_sample
        return out

    def _partner(self, kind: str, obstacles, agent, goal):
        """The partner states of ``kind``: (obstacles, agent)."""
        n, height, width = obstacles.shape
        if kind == "move":  # a random action that moves the agent (it stays where none does)
            return obstacles, moved_cells(obstacles, agent)
        # "obstacle": one more obstacle on a uniformly random free cell (not the agent's or goal's)
        free = ~obstacles.reshape(n, -1)
        rows = torch.arange(n, device=agent.device)
        free[rows, agent[:, 0] * width + agent[:, 1]] = False
        if goal is not None:
            free[rows, goal[:, 0] * width + goal[:, 1]] = False
        weights = free.float()
        if kind == "obstacle_near":  # distance d w.p. ~ 1 / d (among those with a free cell), then a cell
            dist = l1_distance_map(agent, height, width).reshape(n, -1)
            per_distance = torch.zeros(n, height + width, device=agent.device).scatter_add_(1, dist, weights)
            weights = weights / (dist.clamp_min(1) * per_distance.gather(1, dist).clamp_min(1))
        weights[weights.sum(-1) == 0] = 1.0  # a full map: nothing to add (never in practice)
        cell = torch.multinomial(weights, 1).squeeze(-1)
        added = obstacles.reshape(n, -1).clone()
        added[rows, cell] |= free[rows, cell]
        return added.reshape(n, height, width), agent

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
        distractors = None
        if "distractors" in tensordict.keys():
            k = tensordict.get("distractors").shape[-2]
            now = tensordict.get("distractors").reshape(-1, k, 2).to(dev, torch.int64)
            later = tensordict.get(("next", "distractors")).reshape(-1, k, 2).to(dev, torch.int64)
            dirs = None
            if self.walk_steps:  # the distractors' moves along the walk, shared like its actions
                dirs = torch.randint(NUM_ACTIONS, (self.walk_groups, self.walk_steps, k)).to(dev)
            distractors = (now, later, dirs)
        obs = self._render(obstacles, agent, shown, None if distractors is None else distractors[0])
        nxt_obs = self._render(obstacles, nxt_agent, shown, None if distractors is None else distractors[1])
        nxt = tensordict.get("next")
        extra = {}
        if self.successors or self.walk_steps or self.partners:
            action = tensordict.get("action").reshape(-1).to(dev, torch.int64)
            walk = torch.randint(NUM_ACTIONS, (self.walk_groups, self.walk_steps)).to(dev) if self.walk_steps else None
            mine = self._views(obstacles, agent, action, shown, walk, distractors)
            extra = {k: v for k, v in mine.items() if isinstance(k, tuple) and k[0] in ("successors", "walk")}
            for kind in self.partners:
                p_obstacles, p_agent = self._partner(kind, obstacles, agent, shown)
                for key, value in self._views(p_obstacles, p_agent, action, shown, walk, distractors).items():
                    extra[("partners", kind, *((key,) if isinstance(key, str) else key))] = value
            extra = {k: v.reshape(*shape, *v.shape[1:]) for k, v in extra.items()}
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
        for key, value in extra.items():
            out.set(key, value)
        for key in ("index",):  # sampler bookkeeping that TorchRL may have added
            if key in tensordict.keys():
                out.set(key, tensordict.get(key))
        return out

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)
