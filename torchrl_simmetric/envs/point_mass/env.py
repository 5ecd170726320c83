"""The Egocentric Point Mass env: Nav2D's task with MuJoCo point-mass physics and an egocentric
camera, as a batched TorchRL environment."""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite

from torchrl_simmetric.envs.common import (
    StatefulBatchedEnv,
    check_action,
    check_batch_size,
    check_int_params,
    goal_task_specs,
)
from torchrl_simmetric.envs.grid import MAX_GRID_SIZE
from torchrl_simmetric.envs.layouts import Nav2DParams, WorldPool, get_layout
from torchrl_simmetric.envs.point_mass import expert
from torchrl_simmetric.envs.point_mass.mjcf import PARKED, POINT_MASS_ACTIONS, point_mass_xml
from torchrl_simmetric.envs.point_mass.render import MujocoCamera, render_egocentric

__all__ = ["EgocentricPointMassEnv"]


class EgocentricPointMassEnv(StatefulBatchedEnv):
    """Goal-reaching with point-mass physics and an egocentric camera (Black, "Recursive
    State Similarity Metrics", Sec. 5.1).

    ## Description
    Nav2D's task (obstacles on a grid of cells, start and goal redrawn every episode, a path
    guaranteed) with a point mass simulated by MuJoCo: actions set the agent's acceleration,
    and the agent slides, collides with obstacles and walls, and carries momentum. The camera
    follows the agent, so only part of the arena is in view; a black line points to the goal.
    One env object simulates ``batch_size`` arenas (one ``MjData`` each, on one shared
    ``MjModel``, stepped on the CPU); images are rendered in torch on ``device``.

    ## Observation Space
    ``"observation"``: uint8 ``[*B, 3 * frame_stack, S, S]``, the last ``frame_stack`` RGB
    frames, oldest first (see :func:`render_egocentric` for what is drawn). Networks take it
    as float: :class:`~torchrl_simmetric.modules.CoordConvEncoder` scales uint8 input to [0, 1].
    ``"achieved_goal"`` (the agent's position), ``"desired_goal"`` (the goal's position) and
    ``"velocity"``: float32 ``[*B, 2]``, (row, col) in cell units (per second for the velocity).
    What determines the image, for datasets that store states and render at sample time:
    ``"frame_positions"`` float32 ``[*B, frame_stack, 2]`` (the agent's position in each
    stacked frame, oldest first) and ``"layout"`` bool ``[*B, G, G]`` (the obstacle cells).

    ## Action Space
    Categorical int64 ``[*B]``, 8 actions: the accelerations :data:`POINT_MASS_ACTIONS`
    (the released code's 4 axis and 4 diagonal directions, in its order).

    ## Transition Dynamics
    The action's control is held for ``frame_skip`` MuJoCo steps of ``timestep`` seconds.
    Joint damping gives a top speed of ``gear / damping`` cells per second along an axis.

    ## Reward
    ``("next", "reward")`` float32 ``[*B, 1]``: 0 on reaching the goal, -1 otherwise.

    ## Starting State
    Drawn by a Nav2D layout (``"random"``: ``num_obstacles`` unit obstacles, start and goal at
    free cell centres with L1 cell distance >= ``min_goal_dist`` and a path between them); the
    agent starts at rest at its start cell's centre.

    ## Episode End
    ``terminated`` once the agent's centre is within ``goal_radius`` of the goal; ``truncated``
    after ``max_steps`` steps (the released code: 120).

    ## Arguments
    Args:
        grid_size: cells per side of the arena.
        num_obstacles: obstacles drawn per episode (unit cells).
        min_goal_dist: minimum L1 distance in cells between start and goal.
        max_steps: steps before truncation.
        layout: a registered Nav2D layout (``"random"`` or ``"corridor"``).
        image_size: side of the rendered frames, in pixels.
        view_size: side of the square window in view, in cells.
        frame_stack: frames per observation (the released code stacked 2, so that velocity
            can be seen).
        frame_skip: MuJoCo steps per env step (the released code: 5).
        goal_radius: distance to the goal that counts as reaching it (the released code: 0.5).

    Keyword Args:
        renderer: ``"torch"`` (default: the vectorised rasteriser of :func:`render_egocentric`)
            or ``"mujoco"`` (MuJoCo's offscreen camera, needs OpenGL; see :meth:`render_mujoco`).
        agent_radius, mass, damping, gear, timestep: the physics.
        batch_size: ``()`` or ``(N,)``.
        device: where outputs (and rendering) live; physics always runs on the CPU.
        seed: seed of the env's ``torch.Generator`` (drawn from torch's global RNG if None). The
            same seed and batch size give the same episodes (layouts are drawn in chunks that
            grow with the batch, so another batch size gives other layouts).

    Examples:
        >>> env = EgocentricPointMassEnv(batch_size=(4,), seed=0)
        >>> td = env.reset()
        >>> td["observation"].shape
        torch.Size([4, 6, 64, 64])
        >>> td = env.step(td.set("action", env.expert_action(td)))
    """

    NUM_ACTIONS = len(POINT_MASS_ACTIONS)
    #: ``frame_skip`` is physics sub-steps inside one step, not TorchRL's repeat-the-step wrapper.
    _has_frame_skip = True

    def __init__(  # noqa: PLR0913 (the constructor of a configurable env)
        self,
        grid_size: int = 10,
        num_obstacles: int = 10,
        min_goal_dist: int = 5,
        max_steps: int = 120,
        layout: str = "random",
        image_size: int = 64,
        view_size: float = 6.0,
        frame_stack: int = 2,
        frame_skip: int = 5,
        goal_radius: float = 0.5,
        *,
        renderer: str = "torch",
        agent_radius: float = 0.3,
        mass: float = 1.0,
        damping: float = 2.0,
        gear: float = 5.0,
        timestep: float = 0.02,
        batch_size: Sequence[int] | torch.Size = (),
        device: torch.device | str | None = None,
        seed: int | None = None,
    ):
        batch_size = check_batch_size("EgocentricPointMassEnv", batch_size, "arenas")
        check_int_params(
            ("grid_size", grid_size, 2),
            ("num_obstacles", num_obstacles, 0),
            ("min_goal_dist", min_goal_dist, 1),
            ("max_steps", max_steps, 1),
            ("image_size", image_size, 8),
            ("frame_stack", frame_stack, 1),
            ("frame_skip", frame_skip, 1),
        )
        for name, value in (
            ("view_size", view_size),
            ("goal_radius", goal_radius),
            ("agent_radius", agent_radius),
            ("mass", mass),
            ("damping", damping),
            ("gear", gear),
            ("timestep", timestep),
        ):
            if not float(value) > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}.")
        if grid_size > MAX_GRID_SIZE:
            raise ValueError(f"grid_size must be <= {MAX_GRID_SIZE}, got {grid_size}.")
        if renderer not in ("torch", "mujoco"):
            raise ValueError(f'renderer must be "torch" or "mujoco", got {renderer!r}.')
        if agent_radius >= 0.5:
            raise ValueError(f"agent_radius={agent_radius} does not fit through a one-cell gap: use a radius < 0.5.")
        self.params = Nav2DParams(grid_size, num_obstacles, 1, min_goal_dist)
        self.layout_name = layout
        get_layout(layout).check(self.params)
        self.grid_size, self.num_obstacles, self.min_goal_dist = grid_size, num_obstacles, min_goal_dist
        self.max_steps, self.image_size, self.view_size = max_steps, image_size, float(view_size)
        self.frame_stack, self.frame_skip, self.goal_radius = frame_stack, frame_skip, float(goal_radius)
        self.renderer = renderer
        self.physics = dict(
            agent_radius=float(agent_radius),
            mass=float(mass),
            damping=float(damping),
            gear=float(gear),
            timestep=float(timestep),
        )
        device = torch.device(device) if device is not None else torch.device("cpu")
        super().__init__(device=device, batch_size=batch_size)
        self._num_worlds = batch_size.numel() if len(batch_size) else 1
        self._make_spec()
        self._generator = torch.Generator()  # layouts are drawn on the CPU, next to the physics
        self._worlds = WorldPool(
            layout, self.params, self._generator, torch.device("cpu"), chunk=max(4 * self._num_worlds, 64)
        )
        self._build_physics()
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()).item())
        self.set_seed(seed)

    @property
    def constructor_kwargs(self) -> dict:
        """The arguments that rebuild this env (recorded with datasets and runs)."""
        return {
            "grid_size": self.grid_size,
            "num_obstacles": self.num_obstacles,
            "min_goal_dist": self.min_goal_dist,
            "max_steps": self.max_steps,
            "layout": self.layout_name,
            "image_size": self.image_size,
            "view_size": self.view_size,
            "frame_stack": self.frame_stack,
            "frame_skip": self.frame_skip,
            "goal_radius": self.goal_radius,
            "renderer": self.renderer,
            **self.physics,
        }

    @property
    def step_seconds(self) -> float:
        """Simulated seconds per env step."""
        return self.frame_skip * self.physics["timestep"]

    # ------------------------------------------------------------------ specs and state
    def _make_spec(self) -> None:
        shape, dev, g, s = self.batch_size, self.device, float(self.grid_size), self.image_size
        position = Bounded(0.0, g, shape=(*shape, 2), dtype=torch.float32, device=dev)
        top_speed = 2 * self.physics["gear"] / self.physics["damping"]
        self.observation_spec = Composite(
            observation=Bounded(0, 255, shape=(*shape, 3 * self.frame_stack, s, s), dtype=torch.uint8, device=dev),
            achieved_goal=position,
            desired_goal=position.clone(),
            velocity=Bounded(-top_speed, top_speed, shape=(*shape, 2), dtype=torch.float32, device=dev),
            frame_positions=Bounded(0.0, g, shape=(*shape, self.frame_stack, 2), dtype=torch.float32, device=dev),
            layout=Categorical(2, shape=(*shape, self.grid_size, self.grid_size), dtype=torch.bool, device=dev),
            shape=shape,
            device=dev,
        )
        self.action_spec, self.reward_spec, self.done_spec = goal_task_specs(self.NUM_ACTIONS, shape, dev)

    def _build_physics(self) -> None:
        n, g = self._num_worlds, self.grid_size
        self._num_boxes = get_layout(self.layout_name).max_obstacle_cells(self.params)
        base = mujoco.MjModel.from_xml_string(
            point_mass_xml(
                g, num_boxes=self._num_boxes, **self.physics, view_size=self.view_size, goal_radius=self.goal_radius
            )
        )
        self._model = base
        self._datas = [mujoco.MjData(base) for _ in range(n)]
        mocap = base.body_mocapid
        self._box_mocap = [
            int(mocap[mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, f"obstacle_{k}")])
            for k in range(self._num_boxes)
        ]
        self._goal_mocap = int(mocap[mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "goal")])
        self._camera = None  # a MujocoCamera, made on first use (renderer="mujoco")
        self._controls = np.asarray(POINT_MASS_ACTIONS, dtype=np.float64)
        self._obstacles = torch.zeros(n, g, g, dtype=torch.bool)
        self._goal = torch.zeros(n, 2)
        self._goal_cell = torch.zeros(n, 2, dtype=torch.int64)
        self._qpos = np.zeros((n, 2))
        self._qvel = np.zeros((n, 2))
        self._steps = torch.zeros(n, dtype=torch.int64)
        self._started = torch.zeros(n, dtype=torch.bool)
        self._frame_pos = torch.zeros(n, self.frame_stack, 2)
        self._frames = torch.zeros(
            n, self.frame_stack, 3, self.image_size, self.image_size, dtype=torch.uint8, device=self.device
        )
        self._reached = torch.zeros(n, g, dtype=torch.int64)
        self._planes = torch.zeros(n, (g * g).bit_length(), g, dtype=torch.int64)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        self._generator.manual_seed(int(seed))
        self._worlds.clear()

    # ------------------------------------------------------------------ reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        idx = torch.arange(self._num_worlds)
        if tensordict is not None and "_reset" in tensordict.keys():
            idx = idx[tensordict.get("_reset").reshape(self._num_worlds).cpu()]
        if len(idx):
            obstacles, start, goal, reached, planes = self._worlds.take(len(idx))
            self._obstacles[idx], self._goal_cell[idx] = obstacles, goal
            self._goal[idx] = goal.float() + 0.5
            self._reached[idx], self._planes[idx] = reached, planes
            self._steps[idx] = 0
            self._started[idx] = True
            counts = obstacles.flatten(1).sum(-1)
            if int(counts.max()) > self._num_boxes:
                raise RuntimeError(
                    f"layout {self.layout_name!r} drew {int(counts.max())} obstacle cells, more than its "
                    f"max_obstacle_cells ({self._num_boxes}): fix the layout's max_obstacle_cells."
                )
            for j, i in enumerate(idx.tolist()):
                model, data = self._model, self._datas[i]
                mujoco.mj_resetData(model, data)
                cells = obstacles[j].nonzero().numpy()
                boxes = np.tile(np.asarray(PARKED), (self._num_boxes, 1))
                boxes[: len(cells), :2] = cells + 0.5
                boxes[: len(cells), 2] = 0.0
                data.mocap_pos[self._box_mocap] = boxes
                data.mocap_pos[self._goal_mocap, :2] = self._goal[i].numpy()
                data.qpos[:] = start[j].numpy() + 0.5
                mujoco.mj_forward(model, data)
                self._qpos[i], self._qvel[i] = data.qpos, data.qvel
            self._frame_pos[idx] = torch.from_numpy(self._qpos[idx.numpy()]).float().unsqueeze(1)
            frame = self._render(idx)
            # Out of place: the last step's output holds a view of the old frames.
            self._frames = self._frames.clone()
            self._frames[idx.to(self.device)] = frame.unsqueeze(1).expand(-1, self.frame_stack, -1, -1, -1)
        flags = torch.zeros(self._num_worlds, 1, dtype=torch.bool, device=self.device)
        return self._output(done=flags, terminated=flags.clone(), truncated=flags.clone())

    def _render(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        idx = torch.arange(self._num_worlds) if idx is None else idx
        if self.renderer == "mujoco":
            return self.render_mujoco(idx)
        position = torch.from_numpy(self._qpos[idx.numpy()]).float().to(self.device)
        return render_egocentric(
            self._obstacles[idx].to(self.device),
            position,
            self._goal[idx].to(self.device),
            image_size=self.image_size,
            view_size=self.view_size,
            goal_radius=self.goal_radius,
            agent_radius=self.physics["agent_radius"],
        )

    def render_mujoco(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """Frames of arenas ``idx`` from MuJoCo's own orthographic camera on the agent (an
        OpenGL context is needed: ``MUJOCO_GL=egl`` on a headless machine), with the goal line
        drawn over them as :func:`render_egocentric` draws it (see
        :class:`~torchrl_simmetric.envs.point_mass.render.MujocoCamera`): uint8 ``[n, 3, S, S]``.
        Slow on a CPU (software OpenGL); the torch rasteriser is the default."""
        idx = torch.arange(self._num_worlds) if idx is None else idx
        if self._camera is None:
            self._camera = MujocoCamera(self._model, self.image_size)
        position = torch.from_numpy(self._qpos[idx.numpy()]).float().to(self.device)
        datas = [self._datas[i] for i in idx.tolist()]
        return self._camera(datas, position, self._goal[idx].to(self.device), view_size=self.view_size)

    def _output(self, **entries) -> TensorDictBase:
        dev, shape = self.device, self.batch_size
        n = self._num_worlds
        obs = self._frames.reshape(n, 3 * self.frame_stack, self.image_size, self.image_size)
        entries.update(
            observation=obs,
            achieved_goal=torch.from_numpy(self._qpos).float().to(dev),
            # Copies: the env's state tensors are updated in place at resets.
            desired_goal=self._goal.to(dev, copy=True),
            velocity=torch.from_numpy(self._qvel).float().to(dev),
            frame_positions=self._frame_pos.to(dev, copy=True),
            layout=self._obstacles.to(dev, copy=True),
        )
        return TensorDict(
            {k: v.reshape(*shape, *v.shape[1:]) for k, v in entries.items()}, batch_size=shape, device=dev
        )

    def _check_action(self, action: torch.Tensor | None) -> torch.Tensor:
        return check_action(
            action,
            env_name="EgocentricPointMassEnv",
            batch_size=self.batch_size,
            num_actions=self.NUM_ACTIONS,
            device=torch.device("cpu"),  # the physics runs on the CPU
            world="arena",
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not bool(self._started.all()):
            raise RuntimeError("EgocentricPointMassEnv.step called before reset: call env.reset() first.")
        action = self._check_action(tensordict.get("action", None)).numpy()
        controls, skip = self._controls[action], self.frame_skip
        model = self._model
        for i, data in enumerate(self._datas):
            data.ctrl[:] = controls[i]
            mujoco.mj_step(model, data, skip)
            self._qpos[i], self._qvel[i] = data.qpos, data.qvel
        self._steps += 1
        distance = (torch.from_numpy(self._qpos).float() - self._goal).norm(dim=-1)
        terminated = distance <= self.goal_radius
        truncated = (self._steps >= self.max_steps) & ~terminated
        self._frame_pos = torch.cat((self._frame_pos[:, 1:], torch.from_numpy(self._qpos).float().unsqueeze(1)), 1)
        self._frames = torch.cat((self._frames[:, 1:], self._render().unsqueeze(1)), 1)
        dev = self.device
        reward = terminated.to(torch.float32) - 1.0
        return self._output(
            reward=reward.unsqueeze(-1).to(dev),
            done=(terminated | truncated).unsqueeze(-1).to(dev),
            terminated=terminated.unsqueeze(-1).to(dev),
            truncated=truncated.unsqueeze(-1).to(dev),
        )

    def successor_states(self, obstacles: torch.Tensor, position: torch.Tensor, velocity: torch.Tensor):
        """The state after each action from any given states: MuJoCo run from ``(position,
        velocity)`` in the arena ``obstacles`` for one env step per action (the datasets'
        successors, ``targets="successors"``). The env's own arenas are left alone.

        Args:
            obstacles: bool ``[N, G, G]`` obstacle cells.
            position, velocity: float ``[N, 2]`` (row, col), cells and cells per second.

        Returns:
            ``(position, velocity)``, float32 ``[N, NUM_ACTIONS, 2]`` each.
        """
        model, skip = self._model, self.frame_skip
        data = getattr(self, "_scratch", None)
        if data is None:
            data = self._scratch = mujoco.MjData(model)
        obstacles = obstacles.cpu()
        qpos, qvel = position.detach().double().cpu().numpy(), velocity.detach().double().cpu().numpy()
        n = len(qpos)
        out_pos = np.empty((n, self.NUM_ACTIONS, 2))
        out_vel = np.empty((n, self.NUM_ACTIONS, 2))
        for i in range(n):
            cells = obstacles[i].nonzero().numpy()
            if len(cells) > self._num_boxes:
                raise ValueError(f"{len(cells)} obstacle cells, more than this env's {self._num_boxes} boxes.")
            boxes = np.tile(np.asarray(PARKED), (self._num_boxes, 1))
            boxes[: len(cells), :2] = cells + 0.5
            boxes[: len(cells), 2] = 0.0
            for a in range(self.NUM_ACTIONS):
                mujoco.mj_resetData(model, data)
                data.mocap_pos[self._box_mocap] = boxes
                data.qpos[:], data.qvel[:] = qpos[i], qvel[i]
                data.ctrl[:] = self._controls[a]
                mujoco.mj_step(model, data, skip)
                out_pos[i, a], out_vel[i, a] = data.qpos, data.qvel
        return torch.from_numpy(out_pos).float(), torch.from_numpy(out_vel).float()

    # ------------------------------------------------------------------ expert
    def expert_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The action that best follows a shortest cell path to the goal, for every arena: the
        controller of :func:`~torchrl_simmetric.envs.point_mass.expert.expert_action`, on the
        BFS distance fields computed when the layouts were drawn.

        The expert acts on the env's current arenas: ``tensordict`` must be the env's latest
        output (its ``"achieved_goal"`` / ``"velocity"`` are read; the obstacle map is the
        env's own, since an egocentric image shows only part of it).

        Returns:
            int64 ``[*B]``.
        """
        shape = tensordict.batch_size
        position = tensordict.get("achieved_goal").reshape(-1, 2).cpu().float()
        velocity = tensordict.get("velocity").reshape(-1, 2).cpu().float()
        current = torch.from_numpy(self._qpos).float()
        if position.shape != current.shape or not torch.allclose(position, current, atol=1e-5):
            raise ValueError(
                "expert_action needs the env's current state: pass the tensordict the env last returned "
                "(reset() or step()['next']), not a stored or edited one."
            )
        action = expert.expert_action(
            position,
            velocity,
            self._goal,
            goal_cell=self._goal_cell,
            reached=self._reached,
            planes=self._planes,
            grid_size=self.grid_size,
            top_speed=self.physics["gear"] / self.physics["damping"],
            velocity_decay=math.exp(-self.physics["damping"] / self.physics["mass"] * self.step_seconds),
        )
        return action.reshape(shape).to(self.device)
