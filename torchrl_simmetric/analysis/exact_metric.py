"""Exact recursive state similarity metrics on small deterministic tabular MDPs (an oracle)."""
from __future__ import annotations

import torch

from torchrl_simmetric.objectives.recursive_metric import ActionReduction, reduce_actions

__all__ = ["exact_recursive_metric"]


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
