"""Compact on-disk encoding of Egocentric Point Mass transitions, rendered back at sample time.

An egocentric frame is a function of (obstacle cells, agent position, goal), so a transition
stores the agent positions of its stacked frames and the next position (fixed point, 1/512 of
a cell), the velocities, the goal, action, reward and flags, and the index of its episode;
each episode's obstacle map is stored once. Rendering a batch of frames is cheaper than
reading the 48 KB of images (observation and next, 2 stacked 64x64 RGB frames each) per
transition. The stored observations have the goal masked out (no
goal disk, no goal line), as the paper's datasets do.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Transform

from torchrl_simmetric.envs.point_mass import EgocentricPointMassEnv, render_egocentric

__all__ = ["PointMassCodec", "PointMassDecoder", "POSITION_SCALE", "WithinRadius"]

#: Stored positions are ``round(position * POSITION_SCALE)`` in int16 (grids up to 63 cells).
POSITION_SCALE = 512.0


def _to_fixed(position: torch.Tensor) -> torch.Tensor:
    return (position * POSITION_SCALE).round().to(torch.int16)


def _from_fixed(stored: torch.Tensor) -> torch.Tensor:
    return stored.to(torch.float32) / POSITION_SCALE


class WithinRadius:
    """Goal test of the point mass on its stored records (positions in fixed point): the next
    position within ``radius`` of the desired goal. Called on a tensordict, returns bool
    ``[*B, 1]``; :meth:`reward` is the matching sparse reward."""

    def __init__(self, radius: float):
        self.radius = float(radius)

    def __call__(self, tensordict: TensorDictBase) -> torch.Tensor:
        gap = tensordict.get(("next", "achieved_goal")).float() - tensordict.get("desired_goal").float()
        return gap.norm(dim=-1, keepdim=True) <= self.radius * POSITION_SCALE

    def reward(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self(tensordict).to(torch.float32) - 1.0


class PointMassCodec:
    """Turns collector batches of :class:`EgocentricPointMassEnv` into compact records and back."""

    env_name = "point_mass"
    env_class = EgocentricPointMassEnv

    def __init__(self, env_kwargs: dict):
        self.env_kwargs = dict(env_kwargs)
        probe = EgocentricPointMassEnv(**{**self.env_kwargs, "image_size": 8}, seed=0)
        self.render_kwargs = dict(
            image_size=int(self.env_kwargs.get("image_size", 64)),
            view_size=probe.view_size,
            goal_radius=probe.goal_radius,
            agent_radius=probe.physics["agent_radius"],
        )
        self._within = WithinRadius(self.render_kwargs["goal_radius"])

    def make_env(self, **kwargs) -> EgocentricPointMassEnv:
        return EgocentricPointMassEnv(**{**self.env_kwargs, **kwargs})

    def episode_record(self, frames: TensorDictBase) -> TensorDict:
        """Per-episode data (the obstacle cells) from the first frame of each episode."""
        return TensorDict({"obstacles": frames.get("layout").clone()}, batch_size=frames.batch_size)

    def transition_record(self, frames: TensorDictBase, episode: torch.Tensor) -> TensorDict:
        """The compact record of flat collector frames ``[F]`` (about 33 bytes with 2 frames)."""
        nxt = frames.get("next")
        return TensorDict(
            {
                "episode": episode.to(torch.int32),
                "action": frames.get("action").to(torch.int8),
                "frame_positions": _to_fixed(frames.get("frame_positions")),
                "desired_goal": _to_fixed(frames.get("desired_goal")),
                "velocity": frames.get("velocity").to(torch.float16),
                ("next", "achieved_goal"): _to_fixed(nxt.get("achieved_goal")),
                ("next", "velocity"): nxt.get("velocity").to(torch.float16),
                ("next", "reward"): nxt.get("reward").to(torch.int8),
                ("next", "done"): nxt.get("done"),
                ("next", "terminated"): nxt.get("terminated"),
                ("next", "truncated"): nxt.get("truncated"),
            },
            batch_size=frames.batch_size,
        )

    def decoder(
        self,
        episodes: TensorDictBase | None,
        device: torch.device | str | None = None,
        *,
        show_goal: bool = False,
        successors: bool = False,
        walk_steps: int = 0,
        walk_groups: int = 1,
        partners=(),
    ) -> PointMassDecoder:
        """The decoding transform; ``episodes=None`` when each record carries its ``"obstacles"``;
        ``show_goal`` draws the goal (hindsight replay, see :class:`PointMassDecoder`)."""
        if walk_steps or partners:
            raise ValueError(
                "point-mass datasets do not render walks or partner states yet: use multi_step.targets="
                "latent_model or successors, without partners, with env=point_mass."
            )
        obstacles = None if episodes is None else episodes.get("obstacles")
        # successors: MuJoCo run from each stored state for every action, by a one-arena env
        simulator = self.make_env(batch_size=(), seed=0, image_size=8) if successors else None
        return PointMassDecoder(
            obstacles, show_goal=show_goal, device=device, simulator=simulator, **self.render_kwargs
        )

    def goal_reached(self, records: TensorDictBase) -> torch.Tensor:
        """The hindsight goal test on stored records: bool ``[*B, 1]``, the next position within
        ``goal_radius`` of the desired goal (see :class:`WithinRadius`)."""
        return self._within(records)

    def goal_reward(self, records: TensorDictBase) -> torch.Tensor:
        """The env's sparse reward on stored records: float32 ``[*B, 1]``, 0 within the goal radius, else -1."""
        return self._within.reward(records)


class PointMassDecoder(Transform):
    """Replay-buffer transform: compact point-mass records -> egocentric observations.

    Renders ``"observation"`` and ``("next", "observation")`` (uint8 ``[B, 3 k, S, S]``, the
    stacked frames) with :func:`~torchrl_simmetric.envs.render_egocentric` from the episode's
    obstacle cells and the stored positions, the goal masked (``show_goal=False``, the offline
    datasets) or drawn at ``"desired_goal"``. Positions, velocities and the goal come back as
    float32, the action as int64 and the reward as float32, on ``device``.

    Args:
        obstacles: bool ``[E, G, G]`` obstacle cells of every episode (memory-mapped, indexed
            by the records' ``"episode"``), or None when every record carries its own
            ``"obstacles"`` (the hindsight replay buffer).

    Keyword Args:
        show_goal: draw the goal disk and line from ``"desired_goal"``.
        device: where sampled batches go (default: CPU).
        simulator: an :class:`EgocentricPointMassEnv` of the same physics; when given, the
            batch also holds ``("successors", "observation")`` ``[B, 8, 3 k, S, S]`` (and
            ``("successors", "achieved_goal" | "velocity")``): MuJoCo run from each stored
            state (position and velocity, as stored: 1/512 cell and float16) for every action
            (:meth:`EgocentricPointMassEnv.successor_states`).
        image_size, view_size, goal_radius, agent_radius: as the env that collected the data.
    """

    def __init__(
        self, obstacles: torch.Tensor | None, *, show_goal: bool = False, device=None, simulator=None, **render_kwargs
    ):
        super().__init__()
        self.simulator = simulator
        self.obstacles = obstacles
        self.show_goal = show_goal
        self.render_kwargs = render_kwargs
        self.out_device = torch.device(device) if device is not None else torch.device("cpu")

    def _frames(self, obstacles, positions, goal):
        """uint8 ``[B, 3 k, S, S]`` from positions ``[B, k, 2]``."""
        b, k, _ = positions.shape
        frames = render_egocentric(
            obstacles.repeat_interleave(k, 0),
            positions.reshape(b * k, 2),
            None if goal is None else goal.repeat_interleave(k, 0),
            **self.render_kwargs,
        )
        return frames.reshape(b, 3 * k, *frames.shape[-2:])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        dev = self.out_device
        episode = tensordict.get("episode").long()
        shape = episode.shape
        flat = tensordict.reshape(-1)
        if self.obstacles is None:
            obstacles = flat.get("obstacles").to(dev)
        else:
            obstacles = self.obstacles[episode.reshape(-1)].to(dev)
        positions = _from_fixed(flat.get("frame_positions").to(dev))  # [B, k, 2]
        nxt_position = _from_fixed(flat.get(("next", "achieved_goal")).to(dev))
        nxt_positions = torch.cat((positions[:, 1:], nxt_position.unsqueeze(1)), 1)
        goal = _from_fixed(flat.get("desired_goal").to(dev))
        shown = goal if self.show_goal else None
        obs = self._frames(obstacles, positions, shown)
        nxt_obs = self._frames(obstacles, nxt_positions, shown)
        nxt = flat.get("next")
        out = TensorDict(
            {
                "episode": episode.reshape(-1).to(dev),
                "observation": obs,
                "action": flat.get("action").to(dev, torch.int64),
                "achieved_goal": positions[:, -1],
                "desired_goal": goal,
                "velocity": flat.get("velocity").to(dev, torch.float32),
                "frame_positions": positions,
                ("next", "observation"): nxt_obs,
                ("next", "achieved_goal"): nxt_position,
                ("next", "desired_goal"): goal.clone(),
                ("next", "velocity"): nxt.get("velocity").to(dev, torch.float32),
                ("next", "frame_positions"): nxt_positions,
                ("next", "reward"): nxt.get("reward").to(dev, torch.float32),
                ("next", "done"): nxt.get("done").to(dev),
                ("next", "terminated"): nxt.get("terminated").to(dev),
                ("next", "truncated"): nxt.get("truncated").to(dev),
            },
            batch_size=flat.batch_size,
            device=dev,
        )
        if self.simulator is not None:
            velocity = flat.get("velocity").to(torch.float32)
            succ_pos, succ_vel = self.simulator.successor_states(obstacles, positions[:, -1], velocity)
            actions = succ_pos.shape[1]
            stacked = torch.cat(
                (positions[:, 1:].unsqueeze(1).expand(-1, actions, -1, -1), succ_pos.to(dev).unsqueeze(2)), 2
            )  # [B, A, k, 2]
            frames = self._frames(
                obstacles.repeat_interleave(actions, 0),
                stacked.flatten(0, 1),
                None if shown is None else shown.repeat_interleave(actions, 0),
            )
            out.set(("successors", "observation"), frames.reshape(len(frames) // actions, actions, *frames.shape[1:]))
            out.set(("successors", "achieved_goal"), succ_pos.to(dev))
            out.set(("successors", "velocity"), succ_vel.to(dev))
        if "index" in tensordict.keys():  # sampler bookkeeping that TorchRL may have added
            out.set("index", tensordict.get("index").reshape(-1))
        return out.reshape(shape)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)
