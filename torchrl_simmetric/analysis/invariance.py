"""Invariance to what the agent cannot affect: how much a representation moves when only the
distractors of a Nav2D state are redrawn, in units of how much it moves when the agent does.

The score of an encoder f over states x (goal channel masked, as the encoders were trained):

    score(f) = mean_x ||f(x) - f(x~)||_1 / mean_x ||f(x) - f(x+)||_1

``x~`` is x with only the distractor channel redrawn (:meth:`Nav2DEnv.redraw_distractors`:
new cells, fresh noise), ``x+`` is x with the agent one cell away (a random action that moves
it; same distractors, same noise). 0: the distractors are invisible to f; 1: redrawing them
moves f as far as a step of the agent.

The metric of eq. 2 gives ``d(x, x~) = 0`` whenever C does, whatever psi makes of the
distractors' future. Beside the encoders' scores, :func:`metric_invariance` estimates the
metric's own score on a psi with the coupled-walk identity (mean action reduction,
deterministic agent dynamics): ``d(x, y) <= (1 - gamma) sum_t gamma^t E[C(x_t, y_t)]`` over
walks in which both states take the same uniformly random actions and their distractors make
the same random moves and show the same noise. That coupling need not be the optimal one, so
each distance is an upper bound (an estimate of it from ``walks`` samples, truncated where
``gamma^t`` is below ``1e-3``); the score is their ratio.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from torchrl_simmetric.analysis.attention import encode
from torchrl_simmetric.envs.grid import (
    NUM_ACTIONS,
    bounce_step,
    move,
    moved_cells,
    random_directions,
    render_observation,
)
from torchrl_simmetric.envs.nav2d import Nav2DEnv

__all__ = ["invariance_ratio", "invariance_score", "invariance_states", "metric_invariance"]


def invariance_states(env_kwargs: dict, num_states: int = 256, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random start states of the env (with distractors) and their two partners: ``"obstacles"``
    bool ``[N, H, W]``, ``"agent"`` / ``"moved"`` int64 ``[N, 2]`` (the agent and the agent one
    cell away), ``"distractors"`` / ``"redrawn"`` int64 ``[N, k, 2]``."""
    kwargs = {**env_kwargs, "layout": "random"}
    if not int(kwargs.get("distractors", 0)) and not float(kwargs.get("distractor_noise", 0.0)):
        raise ValueError(
            "the invariance score needs an env with distractors: pass env kwargs with distractors=k "
            "(or distractor_noise=p), e.g. those of a run trained with env.distractors=2."
        )
    env = Nav2DEnv(**kwargs, batch_size=(num_states,), seed=seed)
    td = env.reset()
    gen = torch.Generator().manual_seed(seed + 1)
    obstacles = td["observation"][:, 0] > 0
    agent = td["achieved_goal"]
    moved = moved_cells(obstacles, agent, gen)
    k, size = env.distractors, env.grid_size
    return {
        "obstacles": obstacles,
        "agent": agent,
        "moved": moved,
        "distractors": env.distractor_cells if k else torch.zeros(num_states, 0, 2, dtype=torch.int64),
        "redrawn": torch.randint(size, (num_states, k, 2), generator=gen),
        "noise": torch.tensor(env.distractor_noise),
    }


def _noise(shape, p: float, gen: torch.Generator) -> torch.Tensor | None:
    return torch.rand(shape, generator=gen) < p if p else None


def _render(obstacles, agent, distractors, noise_mask) -> torch.Tensor:
    obs = render_observation(obstacles, agent, None, distractors)
    if noise_mask is not None:
        obs[:, 3].masked_fill_(noise_mask, 1.0)
    return obs


@torch.no_grad()
def invariance_ratio(
    encoder: nn.Module, observations: torch.Tensor, redrawn: torch.Tensor, moved: torch.Tensor
) -> dict[str, float]:
    """The score on any env: ``observations`` ``[N, ...]``, the same states with only what the
    agent cannot affect redrawn (``redrawn``, e.g. through the env's hook) and with the agent
    moved one step (``moved``); ``{"score", "distractor_change", "move_change"}``."""
    if not observations.shape == redrawn.shape == moved.shape:
        raise ValueError(
            f"observations, redrawn and moved must have one shape, got {tuple(observations.shape)}, "
            f"{tuple(redrawn.shape)} and {tuple(moved.shape)}."
        )
    z = encode(encoder, torch.cat([observations, redrawn, moved]), autocast=False).double()
    z, z_redrawn, z_moved = z.chunk(3)
    distractor = float((z - z_redrawn).abs().sum(-1).mean())
    move_change = float((z - z_moved).abs().sum(-1).mean())
    score = distractor / move_change if move_change > 0 else math.nan
    return {"score": score, "distractor_change": distractor, "move_change": move_change}


@torch.no_grad()
def invariance_score(encoder: nn.Module, states: dict[str, torch.Tensor], seed: int = 0) -> dict[str, float]:
    """``{"score", "distractor_change", "move_change"}`` of ``encoder`` on the Nav2D states of
    :func:`invariance_states` (:func:`invariance_ratio` on their renders)."""
    gen = torch.Generator().manual_seed(seed)
    p = float(states["noise"])
    obstacles = states["obstacles"]
    shape = obstacles.shape
    now = _noise(shape, p, gen)
    x = _render(obstacles, states["agent"], states["distractors"], now)
    x_redrawn = _render(obstacles, states["agent"], states["redrawn"], _noise(shape, p, gen))
    x_moved = _render(obstacles, states["moved"], states["distractors"], now)
    return invariance_ratio(encoder, x, x_redrawn, x_moved)


@torch.no_grad()
def metric_invariance(
    base_encoder: nn.Module, states: dict[str, torch.Tensor], *, gamma: float = 0.75, walks: int = 16, seed: int = 0
) -> dict[str, float]:
    """The metric of eq. 2 on ``base_encoder`` (psi): the coupled-walk estimates (upper bounds,
    see the module docstring) of ``d(x, x~)`` and ``d(x, x+)`` and their ratio ``"score"``."""
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma!r}.")
    gen = torch.Generator().manual_seed(seed)
    p = float(states["noise"])
    obstacles = states["obstacles"]
    n, size = obstacles.shape[0], obstacles.shape[-1]
    horizon = max(1, math.ceil(math.log(1e-3) / math.log(gamma)))
    obstacles = obstacles.repeat(walks, 1, 1)
    rep = lambda t: t.repeat(walks, *([1] * (t.dim() - 1)))  # noqa: E731
    agent, moved = rep(states["agent"]), rep(states["moved"])
    dist, redrawn = rep(states["distractors"]), rep(states["redrawn"])
    k = dist.shape[1]
    totals = {name: torch.zeros(walks * n, dtype=torch.float64) for name in ("distractor", "move")}
    for t in range(horizon):
        mask = _noise(obstacles.shape, p, gen)
        z = encode(
            base_encoder,
            torch.cat(
                [
                    _render(obstacles, agent, dist, mask),
                    _render(obstacles, agent, redrawn, mask),
                    _render(obstacles, moved, dist, mask),
                ]
            ),
            autocast=False,
        ).double()
        z_x, z_redrawn, z_moved = z.chunk(3)
        weight = (1.0 - gamma) * gamma**t
        totals["distractor"] += weight * (z_x - z_redrawn).abs().sum(-1)
        totals["move"] += weight * (z_x - z_moved).abs().sum(-1)
        # one coupled step: the same action for the agents, the same moves for the distractors
        action = torch.randint(NUM_ACTIONS, (walks * n,), generator=gen)
        agent, moved = move(obstacles, agent, action), move(obstacles, moved, action)
        if k:
            directions = random_directions((walks * n, k), gen, "cpu")
            dist, redrawn = bounce_step(dist, directions, size), bounce_step(redrawn, directions, size)
    distractor = float(totals["distractor"].mean())
    moved_d = float(totals["move"].mean())
    return {
        "score": distractor / moved_d if moved_d > 0 else math.nan,
        "distractor_distance": distractor,
        "move_distance": moved_d,
        "horizon": horizon,
        "walks": walks,
    }
