"""Exact recursive state similarity metrics on small deterministic tabular MDPs (an oracle)."""
from __future__ import annotations

import torch
from torch import nn

from torchrl_simmetric.envs.grid import NUM_ACTIONS, move, render_observation
from torchrl_simmetric.objectives.recursive_metric import ActionReduction, reduce_actions

__all__ = ["exact_obstacle_attention", "exact_recursive_metric"]


def exact_recursive_metric(
    next_state: torch.Tensor,
    base_distance: torch.Tensor,
    *,
    gamma: float,
    action_reduction: str | ActionReduction = "mean",
    tol: float = 1e-10,
    max_iter: int = 100_000,
) -> torch.Tensor:
    """The fixed point of eq. 2 for a deterministic tabular MDP, by value iteration.

    ``d(x, y) = Phi_a [ (1 - gamma) C(x, y, a) + gamma d(T(x, a), T(y, a)) ]``: with
    deterministic transitions the Wasserstein term is the metric at the two next states.
    The update is a gamma-contraction in the sup norm for ``mean`` and ``max`` (and for any
    non-expansive reduction), so the iteration converges to the unique fixed point.

    Args:
        next_state: int64 ``[S, A]``, ``T(s, a)``.
        base_distance: ``C``: ``[S, S]`` or action-dependent ``[S, S, A]``.

    Keyword Args:
        gamma: in ``[0, 1)``.
        action_reduction: ``"mean"``, ``"max"`` or a callable over the last (action) dim.
        tol: stop when an update changes no entry by more than this.

    Returns:
        float64 ``[S, S]``.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must lie in [0, 1), got {gamma}.")
    num_states, num_actions = next_state.shape
    c = base_distance.double()
    if c.dim() == 2:
        c = c.unsqueeze(-1).expand(num_states, num_states, num_actions)
    if c.shape != (num_states, num_states, num_actions):
        raise ValueError(f"base_distance must be [S, S] or [S, S, A], got {tuple(base_distance.shape)}.")
    d = torch.zeros(num_states, num_states, dtype=torch.float64)
    t = next_state.long()
    for _ in range(max_iter):
        # d[T(x, a), T(y, a)] for every pair and action: [S, S, A].
        nxt = d[t.unsqueeze(1), t.unsqueeze(0)]
        new = reduce_actions((1.0 - gamma) * c + gamma * nxt, action_reduction)
        if (new - d).abs().max() < tol:
            return new
        d = new
    raise RuntimeError(f"no convergence within {max_iter} iterations (tol={tol}).")


@torch.no_grad()
def exact_obstacle_attention(
    base_encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    cells: torch.Tensor,
    *,
    gamma: float = 0.75,
    action_reduction: str | ActionReduction = "mean",
    tol: float = 1e-6,
) -> torch.Tensor:
    """What a perfectly trained phi's obstacle attention would be in one Nav2D state: for each
    of ``cells``, the exact fixed point of eq. 2 between the state and the same state with an
    obstacle added at that cell, C being the l1 distance of ``base_encoder``'s latents (psi,
    goal channel masked as in training).

    Each cell gives a tabular MDP of ``2 H W`` states (the agent on any cell of either map,
    the Nav2D moves of each map) solved by :func:`exact_recursive_metric`. Units are those of
    C; ratios between cells compare directly with :func:`~torchrl_simmetric.analysis.obstacle_attention`
    of a trained phi, whose scale is set by its training target.

    Args:
        base_encoder: ``observation [B, 3, H, W] -> z [B, D]``.
        obstacles: bool ``[H, W]``.
        agent: int64 ``[2]``.
        cells: int64 ``[K, 2]`` free cells to add an obstacle at.

    Returns:
        float64 ``[K]``.
    """
    obstacles, agent, cells = obstacles.cpu(), agent.cpu(), cells.cpu()  # the tabular MDP is solved on the CPU
    height, width = obstacles.shape
    n = height * width
    device = next(base_encoder.parameters()).device
    grid = torch.stack(torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij"), -1).reshape(n, 2)
    start = int(agent[0]) * width + int(agent[1])
    out = torch.empty(len(cells), dtype=torch.float64)
    for k, cell in enumerate(cells.tolist()):
        added = obstacles.clone()
        added[cell[0], cell[1]] = True
        maps = torch.stack((obstacles, added))  # [2, H, W]
        # States 0..n-1: the agent on cell i of the map; n..2n-1: the same with the obstacle added.
        per_state = maps.repeat_interleave(n, 0)  # [2n, H, W]
        where = grid.repeat(2, 1)
        moved = [move(per_state, where, torch.full((2 * n,), a, dtype=torch.int64)) for a in range(NUM_ACTIONS)]
        next_state = torch.stack([c[:, 0] * width + c[:, 1] for c in moved], 1)
        next_state[n:] += n
        z = base_encoder(render_observation(per_state, where, None).to(device)).double().cpu()
        base = torch.cdist(z, z, p=1)
        d = exact_recursive_metric(next_state, base, gamma=gamma, action_reduction=action_reduction,
                                   tol=tol * float(base.max().clamp_min(1e-12)))
        out[k] = d[start, n + start]
    return out
