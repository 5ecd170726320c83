"""The paper's Nav2D grid world as a batched TorchRL environment."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite

from torchrl_simmetric.envs.common import (
    StatefulBatchedEnv,
    check_action,
    check_batch_size,
    check_int_params,
    goal_task_specs,
)
from torchrl_simmetric.envs.grid import (
    ACTION_DELTAS,
    MAX_GRID_SIZE,
    NUM_ACTIONS,
    bounce_step,
    distance_at,
    distance_planes,
    draw_distractors,
    neighbour_cells,
    random_directions,
)
from torchrl_simmetric.envs.layouts import Nav2DParams, WorldPool, get_layout

__all__ = ["Nav2DEnv"]


class Nav2DEnv(StatefulBatchedEnv):
    """Goal-reaching on a grid with obstacles (Black, "Recursive State Similarity Metrics", Sec. 5.1).

    ## Description
    An agent moves on a ``grid_size x grid_size`` grid towards a goal cell, around obstacles.
    Obstacles, start and goal are redrawn every episode by a *layout* (see
    :mod:`torchrl_simmetric.envs.layouts`). One env object simulates ``batch_size`` worlds at
    once, in pure torch, on ``device``; worlds that finish are reset individually through
    TorchRL's ``"_reset"`` mask.

    ## Observation Space
    ``"observation"``: float32 ``[*B, 3, H, W]`` with values in {-1, 1}: channel 0 the
    obstacles, channel 1 the agent, channel 2 the goal (the paper's ``grid * 2 - 1``). With
    distractors (or distractor noise) a fourth channel, ``[*B, 4, H, W]``, shows them.
    ``"achieved_goal"`` (the agent's cell) and ``"desired_goal"`` (the goal cell): int64
    ``[*B, 2]``, (row, col).

    ## Action Space
    Categorical int64 ``[*B]``, 4 actions: 0 = row+1, 1 = col+1, 2 = row-1, 3 = col-1.

    ## Transition Dynamics
    The agent moves one cell in the chosen direction; a move off the grid or into an
    obstacle leaves it in place. Deterministic.

    ## Reward
    ``("next", "reward")`` float32 ``[*B, 1]``: 0 on reaching the goal, -1 otherwise.

    ## Starting State
    Drawn by the layout. With ``layout="random"`` (the paper's): ``num_obstacles`` squares of
    side ``obstacle_diameter`` at uniform centres (overlaps allowed), the start uniform over
    free cells, the goal uniform over free cells at L1 distance >= ``min_goal_dist``, the
    whole draw repeated until a path from start to goal exists.

    ## Distractors
    ``distractors=k`` adds k objects the agent cannot affect: each starts on a uniformly random
    cell and moves one cell every step in a uniformly random direction, bouncing off the walls
    (a move off the grid goes the opposite way) and passing over obstacles, agent and goal. They
    are drawn in channel 3 and change nothing else: the worlds, the agent's moves, reward,
    termination and the expert's choices are those of the same seed without them (they draw
    from a generator of their own). ``distractor_noise=p``: every cell of channel 3 is also
    switched on with probability p at every step. :meth:`redraw_distractors` redraws that
    channel of any observation (the hook the analysis' invariance score uses). With
    distractors the env also emits ``"distractor_cells"`` int64 ``[*B, k, 2]`` (what datasets
    record to render the channel again); :attr:`distractor_cells` are the current ones.

    ## Episode End
    ``terminated`` when the agent reaches the goal; ``truncated`` after ``max_steps`` steps
    without reaching it; ``done = terminated | truncated``.

    ## Version History
    * 0.3: ``distractors`` and ``distractor_noise`` (a fourth observation channel).
    * 0.1: the paper's env.

    ## Arguments
    Args:
        grid_size: side of the square grid (20 in the paper).
        num_obstacles: obstacles drawn per episode (15).
        obstacle_diameter: side of each square obstacle, in cells (1). The authors' released
            code paints 2x2 squares for its ``obstacle_diameter=1``; use 2 to reproduce that.
        min_goal_dist: minimum L1 distance between start and goal (10).
        max_steps: steps before truncation (50).
        layout: name of a registered layout: ``"random"`` (default) or ``"corridor"``.

    Keyword Args:
        distractors: moving objects the agent cannot affect (0, the paper: none).
        distractor_noise: per-cell, per-step probability that channel 3 is on (0: none).
        batch_size: number of worlds, ``()`` for one or ``(N,)``.
        device: where all state and outputs live.
        seed: seed of the env's ``torch.Generator`` (drawn from torch's global RNG if None). The
            same seed and batch size give the same episodes (worlds are drawn in chunks that
            grow with the batch, so another batch size gives other worlds).

    Examples:
        >>> from torchrl_simmetric.envs import Nav2DEnv
        >>> env = Nav2DEnv(batch_size=(8,), seed=0)
        >>> td = env.reset()
        >>> td["observation"].shape
        torch.Size([8, 3, 20, 20])
        >>> td["action"] = env.expert_action(td)
        >>> td = env.step(td)
        >>> td["next", "reward"].shape
        torch.Size([8, 1])
    """

    NUM_ACTIONS = NUM_ACTIONS

    def __init__(  # noqa: PLR0913 (the env's documented constructor)
        self,
        grid_size: int = 20,
        num_obstacles: int = 15,
        obstacle_diameter: int = 1,
        min_goal_dist: int = 10,
        max_steps: int = 50,
        layout: str = "random",
        *,
        distractors: int = 0,
        distractor_noise: float = 0.0,
        batch_size: Sequence[int] | torch.Size = (),
        device: torch.device | str | None = None,
        seed: int | None = None,
    ):
        batch_size = check_batch_size("Nav2DEnv", batch_size)
        check_int_params(
            ("grid_size", grid_size, 2),
            ("num_obstacles", num_obstacles, 0),
            ("obstacle_diameter", obstacle_diameter, 1),
            ("min_goal_dist", min_goal_dist, 1),
            ("max_steps", max_steps, 1),
            ("distractors", distractors, 0),
        )
        if isinstance(distractor_noise, bool) or not 0.0 <= float(distractor_noise) < 1.0:
            raise ValueError(
                f"distractor_noise must be a probability in [0, 1), got {distractor_noise!r} (0: no noise)."
            )
        if grid_size > MAX_GRID_SIZE:
            raise ValueError(f"grid_size must be <= {MAX_GRID_SIZE}, got {grid_size}.")
        if min_goal_dist > 2 * (grid_size - 1):
            raise ValueError(
                f"min_goal_dist={min_goal_dist} is larger than the largest L1 distance on a "
                f"{grid_size}x{grid_size} grid ({2 * (grid_size - 1)}): lower min_goal_dist or "
                "raise grid_size."
            )
        self.params = Nav2DParams(grid_size, num_obstacles, obstacle_diameter, min_goal_dist)
        self.layout_name = layout
        self.layout = get_layout(layout)
        self.layout.check(self.params)
        self.grid_size = grid_size
        self.num_obstacles = num_obstacles
        self.obstacle_diameter = obstacle_diameter
        self.min_goal_dist = min_goal_dist
        self.max_steps = max_steps
        self.distractors = int(distractors)
        self.distractor_noise = float(distractor_noise)
        self.num_channels = 4 if (self.distractors or self.distractor_noise) else 3
        device = torch.device(device) if device is not None else torch.device("cpu")
        super().__init__(device=device, batch_size=batch_size)
        self._num_worlds = batch_size.numel() if len(batch_size) else 1
        self._make_spec()
        self._generator = torch.Generator(device=self.device)
        self._expert_generator = torch.Generator(device=self.device)
        self._distractor_generator = torch.Generator(device=self.device)
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()).item())
        self._worlds = WorldPool(
            layout, self.params, self._generator, self.device, chunk=max(4 * self._num_worlds, 256)
        )
        self.set_seed(seed)
        self._allocate_state()

    @property
    def constructor_kwargs(self) -> dict:
        """The arguments that rebuild this env's worlds (recorded with datasets and runs)."""
        return {
            "grid_size": self.grid_size,
            "num_obstacles": self.num_obstacles,
            "obstacle_diameter": self.obstacle_diameter,
            "min_goal_dist": self.min_goal_dist,
            "max_steps": self.max_steps,
            "layout": self.layout_name,
            **({"distractors": self.distractors} if self.distractors else {}),
            **({"distractor_noise": self.distractor_noise} if self.distractor_noise else {}),
        }

    # ------------------------------------------------------------------ specs and state
    def _make_spec(self) -> None:
        size, shape, dev = self.grid_size, self.batch_size, self.device
        cell = Bounded(0, size - 1, shape=(*shape, 2), dtype=torch.int64, device=dev)
        self.observation_spec = Composite(
            observation=Bounded(
                -1.0, 1.0, shape=(*shape, self.num_channels, size, size), dtype=torch.float32, device=dev
            ),
            achieved_goal=cell,
            desired_goal=cell.clone(),
            shape=shape,
            device=dev,
        )
        if self.distractors:
            self.observation_spec["distractor_cells"] = Bounded(
                0, size - 1, shape=(*shape, self.distractors, 2), dtype=torch.int64, device=dev
            )
        self.action_spec, self.reward_spec, self.done_spec = goal_task_specs(self.NUM_ACTIONS, shape, dev)

    def _allocate_state(self) -> None:
        n, size, dev = self._num_worlds, self.grid_size, self.device
        width = size + 2  # the grid with a blocked border, so that a move needs no bounds check
        self._pad_width = width
        # Agent and goal are kept as flat indices into each world's padded grid, so that a step
        # is a handful of 1-D operations: look up the move's offset, one gather of the padded
        # obstacle map, one ``where``.
        self._padded = torch.ones(n, width * width, dtype=torch.bool, device=dev)
        self._pos = torch.zeros(n, dtype=torch.int64, device=dev)
        self._goal_pos = torch.zeros(n, dtype=torch.int64, device=dev)
        self._steps = torch.zeros(n, dtype=torch.int64, device=dev)
        # The parts of the observation that stay fixed during an episode (obstacles, goal, an
        # empty agent channel), so that a step only copies it and marks the agent.
        channels = self.num_channels
        self._static_obs = torch.full((n, channels, size, size), -1.0, device=dev)
        self._distractor_cells = torch.zeros(n, self.distractors, 2, dtype=torch.int64, device=dev)
        self._goal = torch.zeros(n, 2, dtype=torch.int64, device=dev)
        # BFS distance to the goal as bitboards (see grid.distance_planes), for the expert: it
        # depends on the episode only, so it is computed once, when the world is drawn.
        self._reached = torch.zeros(n, size, dtype=torch.int64, device=dev)
        self._planes = torch.zeros(n, (size * size).bit_length(), size, dtype=torch.int64, device=dev)
        self._started = torch.zeros(n, dtype=torch.bool, device=dev)
        self._all_started = False
        # Lookup tables from a padded index: its (row, col) cell and its index in one channel
        # of the observation; per-world offsets into the flattened state.
        local = torch.arange(width * width, device=dev)
        rows, cols = local // width - 1, local % width - 1
        self._cell_of = torch.stack((rows, cols), -1)
        self._obs_index_of = rows * size + cols
        self._pad_base = torch.arange(n, device=dev) * (width * width)
        self._obs_base = torch.arange(n, device=dev) * (channels * size * size) + size * size  # agent channel
        self._offsets = torch.tensor([dr * width + dc for dr, dc in ACTION_DELTAS], dtype=torch.int64, device=dev)
        self._all_actions = torch.arange(NUM_ACTIONS, device=dev).expand(n, NUM_ACTIONS)
        self._last_observation = None  # the latest emitted observation (kept alive, see _is_current)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        self._generator.manual_seed(int(seed))
        self._expert_generator.manual_seed(int(seed) + 1)
        self._distractor_generator.manual_seed(int(seed) + 2)
        self._worlds.clear()  # worlds drawn under the old seed must not leak into the new one

    # ------------------------------------------------------------------ reset / step
    def _padded_index(self, cells: torch.Tensor) -> torch.Tensor:
        return (cells[:, 0] + 1) * self._pad_width + cells[:, 1] + 1

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, size, dev = self._num_worlds, self.grid_size, self.device
        idx = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).to(dev)
            if not bool(mask.all()):
                idx = mask.nonzero().squeeze(-1)
        k = n if idx is None else len(idx)
        if k:
            obstacles, start, goal, reached, planes = self._worlds.take(k)
            channels = self.num_channels
            static = torch.full((k, channels, size * size), -1.0, device=dev)
            static[:, 0].masked_fill_(obstacles.reshape(k, size * size), 1.0)
            goal_flat = goal[:, 0] * size + goal[:, 1]
            static.view(-1).index_fill_(
                0, goal_flat + torch.arange(k, device=dev) * (channels * size * size) + 2 * size * size, 1.0
            )
            padded = torch.nn.functional.pad(obstacles, (1, 1, 1, 1), value=True).reshape(k, -1)
            if idx is None:
                idx = torch.arange(n, device=dev)
            self._goal.index_copy_(0, idx, goal)
            self._static_obs.index_copy_(0, idx, static.view(k, channels, size, size))
            if self.distractors:
                cells = torch.randint(size, (k, self.distractors, 2), generator=self._distractor_generator, device=dev)
                self._distractor_cells.index_copy_(0, idx, cells)
            self._padded.index_copy_(0, idx, padded)
            self._reached.index_copy_(0, idx, reached)
            self._planes.index_copy_(0, idx, planes)
            self._pos.index_copy_(0, idx, self._padded_index(start))
            self._goal_pos.index_copy_(0, idx, self._padded_index(goal))
            self._steps.index_fill_(0, idx, 0)
            if not self._all_started:
                self._started.index_fill_(0, idx, True)
                self._all_started = bool(self._started.all())
        flags = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        return self._output(done=flags, terminated=flags.clone(), truncated=flags.clone())

    def _output(self, **entries) -> TensorDictBase:
        """The env's current worlds as a tensordict (plus ``entries``)."""
        obs = self._static_obs.clone()
        obs.view(-1).index_fill_(0, self._obs_index_of.index_select(0, self._pos) + self._obs_base, 1.0)
        if self.num_channels == 4:  # the static planes' channel 3 is all -1
            draw_distractors(obs, self._distractor_cells, self.distractor_noise, self._distractor_generator)
        self._last_observation = obs
        entries.update(
            observation=obs, achieved_goal=self._cell_of.index_select(0, self._pos), desired_goal=self._goal.clone()
        )
        if self.distractors:
            entries["distractor_cells"] = self._distractor_cells.clone()
        shape = self.batch_size
        if not len(shape):
            entries = {key: value.reshape(value.shape[1:]) for key, value in entries.items()}
        return TensorDict(entries, batch_size=shape, device=self.device)

    def _check_action(self, action: torch.Tensor | None) -> torch.Tensor:
        return check_action(
            action,
            env_name="Nav2DEnv",
            batch_size=self.batch_size,
            num_actions=self.NUM_ACTIONS,
            device=self.device,
            hint='set td["action"] to ',
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self._all_started:
            raise RuntimeError("Nav2DEnv.step called before reset: call env.reset() first.")
        action = self._check_action(tensordict.get("action", None))
        self._pos = pos = self._moved(action)
        self._steps += 1
        if self.distractors:
            self._distractor_cells = self._walked(self._distractor_cells, self._distractor_generator)
        terminated = pos == self._goal_pos
        done = terminated | (self._steps >= self.max_steps)
        return self._output(
            reward=(terminated.to(torch.float32) - 1.0).unsqueeze(-1),
            done=done.unsqueeze(-1),
            terminated=terminated.unsqueeze(-1),
            truncated=(done ^ terminated).unsqueeze(-1),
        )

    def _moved(self, action: torch.Tensor) -> torch.Tensor:
        """Padded indices reached by ``action`` (int64 ``[N]`` or ``[N, K]``) from the agents'
        cells, by the rules of :func:`~torchrl_simmetric.envs.grid.move`: one gather of the
        padded obstacle map instead of bounds checks."""
        pos, base = self._pos, self._pad_base
        if action.dim() == 2:
            pos, base = pos.unsqueeze(1), base.unsqueeze(1)
        target = pos + self._offsets.index_select(0, action.reshape(-1)).view(action.shape)
        blocked = self._padded.view(-1).take(target + base)
        return torch.where(blocked, pos, target)

    # ------------------------------------------------------------------ distractors
    @property
    def distractor_cells(self) -> torch.Tensor:
        """The distractors' current cells: int64 ``[*B, distractors, 2]`` (row, col)."""
        return self._distractor_cells.clone().reshape(*self.batch_size, self.distractors, 2)

    def _walked(self, cells: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One random-walk step of every distractor ``[N, k, 2]``, bouncing off the walls."""
        return bounce_step(cells, random_directions(cells.shape[:2], generator, cells.device), self.grid_size)

    def redraw_distractors(self, observation: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A copy of ``observation`` ``[..., 4, H, W]`` with only the distractor channel redrawn:
        ``distractors`` uniformly random cells (and fresh noise); everything the agent can
        affect is unchanged. The hook of the analysis' invariance score."""
        if self.num_channels != 4:
            raise ValueError("redraw_distractors needs an env with distractors (distractors=k or distractor_noise=p).")
        size = self.grid_size
        if observation.shape[-3:] != (4, size, size):
            raise ValueError(f"observation must be [..., 4, {size}, {size}], got {tuple(observation.shape)}.")
        flat = observation.reshape(-1, 4, size, size).clone()
        cells = torch.randint(size, (flat.shape[0], self.distractors, 2), generator=generator, device=flat.device)
        flat[:, 3] = -1.0
        draw_distractors(flat, cells, self.distractor_noise, generator)
        return flat.reshape(observation.shape)

    # ------------------------------------------------------------------ expert
    def _is_current(self, observation: torch.Tensor, goal: torch.Tensor) -> bool:
        """Whether ``observation`` is the env's own latest output for its current worlds, so
        that the distance fields computed at reset apply.

        Checked by identity (same memory, same shape: the env holds a reference to its latest
        output, so that memory cannot have been reused) and equality of the goals. Anything
        else, including a copy, is treated as foreign worlds and searched afresh. Editing the
        env's own output in place and asking the expert about it is not supported.
        """
        last = self._last_observation
        return (
            last is not None
            and observation.data_ptr() == last.data_ptr()
            and observation.shape == last.shape
            and goal.shape == self._goal.shape
            and torch.equal(goal, self._goal)
        )

    def expert_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """An action on a shortest path to the goal for every world of ``tensordict``.

        Reads the obstacles from ``"observation"`` (channel 0), the agent from
        ``"achieved_goal"`` and the goal from ``"desired_goal"``. When these are the env's
        current worlds (the usual case inside a rollout) the BFS distance field computed at
        reset is reused; otherwise one batched BFS runs for the given worlds. Ties between
        equally short moves are broken at random (the env's expert generator). Where the goal
        is unreachable (only the corridor layout allows that) every action is equally bad and
        a random one is returned.

        Returns:
            int64 ``[*B]``.
        """
        size = self.grid_size
        obs = tensordict.get("observation")
        shape = obs.shape[:-3]
        agent = tensordict.get("achieved_goal").reshape(-1, 2).to(self.device, torch.int64)
        goal = tensordict.get("desired_goal").reshape(-1, 2).to(self.device, torch.int64)
        if self._is_current(obs, goal):
            reached, planes = self._reached, self._planes
            nxt = (
                self._cell_of[self._moved(self._all_actions)]
                if torch.equal(agent, self._cell_of.index_select(0, self._pos))
                else None
            )
        else:
            reached, planes, nxt = None, None, None
        if nxt is None:
            obstacles = obs.reshape(-1, obs.shape[-3], size, size)[:, 0].to(self.device) > 0
            if reached is None:
                reached, planes = distance_planes(obstacles, goal)
            nxt = neighbour_cells(obstacles, agent)
        after = distance_at(reached, planes, nxt, width=size)
        best = after == after.min(-1, keepdim=True).values
        noise = torch.rand(after.shape, generator=self._expert_generator, device=self.device)
        return torch.where(best, noise, torch.full_like(noise, -1.0)).argmax(-1).reshape(shape)
