"""Exact recursive state similarity metrics on small deterministic tabular MDPs (an oracle),
and the yardstick of a trained phi's fidelity to it in Nav2D."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from torchrl_simmetric.analysis.attention import encode
from torchrl_simmetric.envs.grid import NUM_ACTIONS, bfs_distance, move, render_observation, unreachable_distance
from torchrl_simmetric.objectives.recursive_metric import ActionReduction, reduce_actions

__all__ = [
    "exact_cross_metric",
    "exact_obstacle_attention",
    "exact_recursive_metric",
    "fidelity_yardstick",
    "summarise_yardstick",
    "YardstickReference",
    "yardstick_of",
    "yardstick_reference",
]


def exact_cross_metric(
    next_x: torch.Tensor,
    next_y: torch.Tensor,
    base_distance: torch.Tensor,
    *,
    gamma: float,
    action_reduction: str | ActionReduction = "mean",
    tol: float = 1e-10,
    max_iter: int = 100_000,
    init: torch.Tensor | None = None,
) -> torch.Tensor:
    """The fixed point of eq. 2 between the states of two deterministic tabular MDPs that
    share their actions, by value iteration.

    ``D[x, y] = Phi_a [ (1 - gamma) C(x, y, a) + gamma D[T_x(x, a), T_y(y, a)] ]``: a pair of
    one state of each MDP moves to a pair of the same kind, so this block of the metric on
    the union of the two MDPs is a fixed point of its own, and ``x`` and ``y`` from the same
    MDP (``next_x is next_y``) give :func:`exact_recursive_metric`. The update is a
    gamma-contraction in the sup norm (for ``mean``, ``max`` and any non-expansive reduction).

    Args:
        next_x: int64 ``[Sx, A]``, ``T_x(x, a)``.
        next_y: int64 ``[Sy, A]``, ``T_y(y, a)``.
        base_distance: ``C``: ``[Sx, Sy]`` or action-dependent ``[Sx, Sy, A]``.

    Keyword Args:
        gamma: in ``[0, 1)``.
        action_reduction: ``"mean"``, ``"max"`` or a callable over the last (action) dim.
        tol: stop when an update changes no entry by more than this (the result is then
            within ``tol * gamma / (1 - gamma)`` of the fixed point).
        init: optional ``[Sx, Sy]`` start of the iteration (a nearby solution saves steps).

    Returns:
        float64 ``[Sx, Sy]``.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must lie in [0, 1), got {gamma}.")
    (sx, num_actions), sy = next_x.shape, next_y.shape[0]
    if next_y.shape[1] != num_actions:
        raise ValueError(
            f"next_x and next_y need the same actions, got {tuple(next_x.shape)} and {tuple(next_y.shape)}."
        )
    c = base_distance.double()
    if c.dim() == 2:
        c = c.unsqueeze(-1)  # the same C for every action
    if c.shape[:2] != (sx, sy) or c.shape[2] not in (1, num_actions):
        raise ValueError(f"base_distance must be [Sx, Sy] or [Sx, Sy, A], got {tuple(base_distance.shape)}.")
    # Flat index of the next pair (T_x(x, a), T_y(y, a)) in the [Sx * Sy] block: [Sx, Sy, A].
    nxt = next_x.long().unsqueeze(1) * sy + next_y.long().unsqueeze(0)
    d = torch.zeros(sx * sy, dtype=torch.float64) if init is None else init.double().flatten().clone()
    if action_reduction == "mean" and c.shape[2] == 1:
        # Linear: d = (1 - gamma) C + gamma P d, P the uniform policy's pair transitions. A
        # scipy CSR product is ~10x faster than a torch gather of the same entries on a CPU.
        import numpy as np
        from scipy.sparse import csr_matrix

        size = sx * sy
        flat = nxt.reshape(size, num_actions).numpy()
        step = csr_matrix(
            (np.full(flat.size, gamma / num_actions), flat.ravel(), np.arange(0, flat.size + 1, num_actions)),
            shape=(size, size),
        )
        const, d = ((1.0 - gamma) * c[..., 0]).flatten().numpy(), d.numpy()
        for _ in range(max_iter):
            new = const + step @ d
            if np.abs(new - d).max() < tol:
                return torch.from_numpy(new).view(sx, sy)
            d = new
    else:
        for _ in range(max_iter):
            new = reduce_actions((1.0 - gamma) * c + gamma * d[nxt], action_reduction).flatten()
            if (new - d).abs().max() < tol:
                return new.view(sx, sy)
            d = new
    raise RuntimeError(f"no convergence within {max_iter} iterations (tol={tol}).")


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
    num_states = next_state.shape[0]
    if base_distance.shape[:2] != (num_states, num_states) or base_distance.dim() not in (2, 3):
        raise ValueError(f"base_distance must be [S, S] or [S, S, A], got {tuple(base_distance.shape)}.")
    return exact_cross_metric(
        next_state,
        next_state,
        base_distance,
        gamma=gamma,
        action_reduction=action_reduction,
        tol=tol,
        max_iter=max_iter,
    )


def _agent_mdp(obstacles: torch.Tensor, agent: torch.Tensor):
    """The Nav2D MDP of one map restricted to the cells the agent can reach (a closed set):
    the cells ``[S, 2]``, ``T`` in local indices ``[S, A]``, the agent's local index and
    ``local`` ``[H * W]`` (a cell's local index, -1 off the set)."""
    height, width = obstacles.shape
    reach = bfs_distance(obstacles.unsqueeze(0), agent.view(1, 2))[0] < unreachable_distance(height, width)
    flat = reach.flatten().nonzero().squeeze(1)
    cells = torch.stack((flat // width, flat % width), -1)
    local = torch.full((height * width,), -1, dtype=torch.int64)
    local[flat] = torch.arange(len(flat))
    world = obstacles.expand(len(flat), height, width)
    moved = [move(world, cells, torch.full((len(flat),), a, dtype=torch.int64)) for a in range(NUM_ACTIONS)]
    next_state = torch.stack([local[m[:, 0] * width + m[:, 1]] for m in moved], 1)
    return cells, next_state, int(local[int(agent[0]) * width + int(agent[1])]), local


def _with_obstacle(obstacles: torch.Tensor, cell) -> torch.Tensor:
    added = obstacles.clone()
    added[int(cell[0]), int(cell[1])] = True
    return added


@torch.no_grad()
def _cross_attention(
    base_encoder: nn.Module, obstacles, agent, cells, *, gamma, action_reduction, tol, batch_size: int = 2048, base=None
):
    """The exact fixed point between ``(obstacles, agent)`` and the same state with one more
    obstacle at each of ``cells``, from the cross blocks alone (:func:`exact_cross_metric`)
    on the cells the agent can reach in each map (pairs never leave them).

    Returns ``(exact [K], z_added [K, D])``: float64, and psi of each changed state; ``base``
    is ``(mdp, z, d)`` of the unchanged map when already at hand (``d`` warm-starts the solves).
    """
    if base is None:
        mdp = _agent_mdp(obstacles, agent)
        z = (
            encode(
                base_encoder,
                render_observation(obstacles.expand(len(mdp[0]), *obstacles.shape), mdp[0], None),
                batch_size=batch_size,
                autocast=False,
            )
            .cpu()
            .double()
        )
        base = (mdp, z, None)
    (_, next_x, start_x, _), z_x, d_x = base
    maps = [_with_obstacle(obstacles, cell) for cell in cells.tolist()]
    mdps = [_agent_mdp(m, agent) for m in maps]
    # psi of every state of every changed map in one pass (float32: one obstacle moves psi little).
    renders = torch.cat([render_observation(m.expand(len(p[0]), *m.shape), p[0], None) for m, p in zip(maps, mdps)])
    z_all = encode(base_encoder, renders, batch_size=batch_size, autocast=False).cpu().double()
    exact = torch.empty(len(maps), dtype=torch.float64)
    z_added = []
    for k, ((cells_y, next_y, start_y, _), z_y) in enumerate(zip(mdps, z_all.split([len(p[0]) for p in mdps]))):
        c = torch.cdist(z_x, z_y, p=1)
        init = None
        if d_x is not None:  # the changed map's cells are a subset of the unchanged one's
            init = d_x[:, base[0][3][cells_y[:, 0] * obstacles.shape[1] + cells_y[:, 1]]]
        d = exact_cross_metric(
            next_x,
            next_y,
            c,
            gamma=gamma,
            action_reduction=action_reduction,
            tol=tol * float(c.max().clamp_min(1e-12)),
            init=init,
        )
        exact[k] = d[start_x, start_y]
        z_added.append(z_y[start_y])
    return exact, torch.stack(z_added) if z_added else z_x[:0]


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
    solver: str = "cross",
) -> torch.Tensor:
    """What a perfectly trained phi's obstacle attention would be in one Nav2D state: for each
    of ``cells``, the exact fixed point of eq. 2 between the state and the same state with an
    obstacle added at that cell, C being the l1 distance of ``base_encoder``'s latents (psi,
    goal channel masked as in training, float32).

    The two maps make a tabular MDP of ``2 H W`` states (the agent on any cell of either map,
    the Nav2D moves of each map). ``solver="full"`` solves it whole with
    :func:`exact_recursive_metric`; ``"cross"`` (the default, the same numbers within ``tol``
    and many times faster) solves only its cross block with :func:`exact_cross_metric`, on the
    cells the agent can reach in each map. Units are those of C; ratios between cells compare
    directly with :func:`~torchrl_simmetric.analysis.obstacle_attention` of a trained phi,
    whose scale is set by its training target.

    Args:
        base_encoder: ``observation [B, 3, H, W] -> z [B, D]``.
        obstacles: bool ``[H, W]``.
        agent: int64 ``[2]``.
        cells: int64 ``[K, 2]`` free cells to add an obstacle at.

    Keyword Args:
        tol: relative to the largest C.

    Returns:
        float64 ``[K]``.
    """
    obstacles, agent, cells = obstacles.cpu(), agent.cpu(), cells.cpu()  # the tabular MDP is solved on the CPU
    if solver == "cross":
        return _cross_attention(
            base_encoder, obstacles, agent, cells, gamma=gamma, action_reduction=action_reduction, tol=tol
        )[0]
    if solver != "full":
        raise ValueError(f"solver must be 'cross' or 'full', got {solver!r}.")
    height, width = obstacles.shape
    n = height * width
    grid = torch.stack(torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij"), -1).reshape(n, 2)
    start = int(agent[0]) * width + int(agent[1])
    out = torch.empty(len(cells), dtype=torch.float64)
    for k, cell in enumerate(cells.tolist()):
        maps = torch.stack((obstacles, _with_obstacle(obstacles, cell)))  # [2, H, W]
        # States 0..n-1: the agent on cell i of the map; n..2n-1: the same with the obstacle added.
        per_state = maps.repeat_interleave(n, 0)  # [2n, H, W]
        where = grid.repeat(2, 1)
        moved = [move(per_state, where, torch.full((2 * n,), a, dtype=torch.int64)) for a in range(NUM_ACTIONS)]
        next_state = torch.stack([c[:, 0] * width + c[:, 1] for c in moved], 1)
        next_state[n:] += n
        z = encode(base_encoder, render_observation(per_state, where, None), autocast=False).double().cpu()
        base = torch.cdist(z, z, p=1)
        d = exact_recursive_metric(
            next_state,
            base,
            gamma=gamma,
            action_reduction=action_reduction,
            tol=tol * float(base.max().clamp_min(1e-12)),
        )
        out[k] = d[start, n + start]
    return out


def _one_move_cells(obstacles: torch.Tensor, agent: torch.Tensor) -> torch.Tensor:
    """The free in-grid cells next to ``agent``: int64 ``[M, 2]`` (M <= 4)."""
    moved = torch.cat([move(obstacles.unsqueeze(0), agent.view(1, 2), torch.tensor([a])) for a in range(NUM_ACTIONS)])
    return moved[(moved != agent).any(-1)]


#: The exact solves' stopping tolerance (within ``tol * gamma / (1 - gamma)`` of the fixed point;
#: the smallest attentions kept are ``1e-6`` of a one-move unit).
YARDSTICK_TOL = 1e-8


@dataclass(frozen=True)
class YardstickReference:
    """The exact side of :func:`fidelity_yardstick`, solved once for a psi and a set of states:
    what :func:`yardstick_of` needs to measure any number of phis (e.g. one every few hundred
    training steps) at the cost of encoding a few images each.

    Attributes:
        states: per state, ``(grid, agent, neighbours, cells, ring, valid)`` (the map, the
            agent cell, its free neighbours, the chosen cells and their distance index, which
            cells have a defined ratio), or None where the agent is boxed in (no unit).
        exact_rel, psi_rel: float64 ``[N, max_distance]``, as in :func:`fidelity_yardstick`.
        units: float64 ``[N, 2]``: the exact metric's and psi's one-move units.
        num_cells, excluded: int64 ``[max_distance]``.
        batch_size: the encoder batch of these maps.
    """

    states: tuple
    exact_rel: torch.Tensor
    psi_rel: torch.Tensor
    units: torch.Tensor
    num_cells: torch.Tensor
    excluded: torch.Tensor
    batch_size: int


@torch.no_grad()
def yardstick_reference(
    base_encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    goal: torch.Tensor | None = None,
    *,
    max_distance: int = 8,
    cells_per_distance: int = 4,
    gamma: float = 0.75,
    action_reduction: str | ActionReduction = "mean",
    seed: int = 0,
) -> YardstickReference:
    """The exact fixed point's and psi's side of :func:`fidelity_yardstick` (same arguments,
    but phi): the cells drawn and solved once, for :func:`yardstick_of`."""
    obstacles, agent = obstacles.cpu(), agent.cpu()
    goal = None if goal is None else goal.cpu()
    n, height, width = obstacles.shape
    batch_size = max(64, 131_072 // (height * width))  # encoder batches of 2^17 pixels: cache-friendlier
    solve = {"gamma": gamma, "action_reduction": action_reduction, "tol": YARDSTICK_TOL, "batch_size": batch_size}
    gen = torch.Generator().manual_seed(seed)
    rel = {key: torch.full((n, max_distance), math.nan, dtype=torch.float64) for key in ("exact", "psi")}
    num_cells = torch.zeros(max_distance, dtype=torch.int64)
    excluded = torch.zeros(max_distance, dtype=torch.int64)
    units = torch.full((n, 2), math.nan, dtype=torch.float64)
    states = []
    for i in range(n):
        grid, where = obstacles[i], agent[i]
        neighbours = _one_move_cells(grid, where)
        if not len(neighbours):
            states.append(None)  # the agent is boxed in: no unit
            continue
        cells, ring = _pick_cells(grid, where, None if goal is None else goal[i], max_distance, cells_per_distance, gen)
        (unit_exact, unit_psi), (exact, psi_att) = _exact_and_psi_attention(base_encoder, grid, where, cells, **solve)
        units[i] = torch.tensor([unit_exact, unit_psi], dtype=torch.float64)
        valid = exact > 1e-6 * unit_exact
        num_cells += torch.bincount(ring[valid], minlength=max_distance)
        excluded += torch.bincount(ring[~valid], minlength=max_distance)
        for key, att, unit in (("exact", exact, unit_exact), ("psi", psi_att, unit_psi)):
            rel[key][i] = _ring_means(att[valid] / unit, ring[valid], max_distance)
        states.append((grid, where, neighbours, cells, ring, valid))
    return YardstickReference(
        states=tuple(states),
        exact_rel=rel["exact"],
        psi_rel=rel["psi"],
        units=units,
        num_cells=num_cells,
        excluded=excluded,
        batch_size=batch_size,
    )


@torch.no_grad()
def yardstick_of(reference: YardstickReference, encoder: nn.Module) -> dict:
    """:func:`fidelity_yardstick`'s result for ``encoder`` (phi) against a ``reference``
    solved before (:func:`yardstick_reference`): encodes, per state, the state, its one-move
    neighbours and the states with one obstacle added; no solve."""
    n, max_distance = reference.exact_rel.shape
    phi_rel = torch.full((n, max_distance), math.nan, dtype=torch.float64)
    unit_phi = torch.full((n, 1), math.nan, dtype=torch.float64)
    for i, state in enumerate(reference.states):
        if state is None:
            continue
        grid, where, neighbours, cells, ring, valid = state
        unit, att = _encoder_attention(encoder, grid, where, neighbours, cells, reference.batch_size)
        unit_phi[i] = unit
        phi_rel[i] = _ring_means(att[valid] / unit, ring[valid], max_distance)
    units = torch.cat((reference.units[:, :1], unit_phi, reference.units[:, 1:]), dim=1)
    return {
        "exact_rel": reference.exact_rel,
        "phi_rel": phi_rel,
        "psi_rel": reference.psi_rel,
        "num_cells": reference.num_cells,
        "excluded": reference.excluded,
        "units": units,
    }


def fidelity_yardstick(
    base_encoder: nn.Module,
    encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    goal: torch.Tensor | None = None,
    *,
    max_distance: int = 8,
    cells_per_distance: int = 4,
    gamma: float = 0.75,
    action_reduction: str | ActionReduction = "mean",
    seed: int = 0,
) -> dict:
    """phi's obstacle attention beside the exact fixed point of eq. 2 on psi, each in its own
    one-move unit: the yardstick of how faithfully phi learned its training target.

    In each state ``s = (M, a)`` (obstacle map, agent cell), for up to ``cells_per_distance``
    random free cells ``c`` (not the goal) at each L1 distance ``1..max_distance`` from the
    agent, the attention to ``c`` of

    * the exact metric ``d*`` (:func:`exact_obstacle_attention`, the cross-block solve):
      ``d*((M, a), (M + c, a))``, in units of ``mean_{a'} d*((M, a), (M, a'))`` over the free
      cells ``a'`` next to the agent (one solve of map ``M``'s own MDP, shared by the cells);
    * ``encoder`` (phi) and ``base_encoder`` (psi): ``||phi(M, a) - phi(M + c, a)||_1`` in units
      of ``mean_{a'} ||phi(M, a) - phi(M, a')||_1``.

    Both sides define this unit without a scale factor, so the relative attentions compare
    directly (phi's training target is C rescaled, ``base_scale``). Everything is encoded in
    float32 (one obstacle moves a latent by little; bf16 rounding is of that order). Cells
    whose exact attention is ~0 (below ``1e-6`` units; nothing there reaches the agent, so the
    ratio is undefined) are left out and counted. To measure several phis on one psi, solve
    once with :func:`yardstick_reference` and call :func:`yardstick_of` per phi (this function
    is the two in a row).

    Args:
        base_encoder: psi, ``observation [B, 3, H, W] -> z [B, D]``.
        encoder: phi, the same signature.
        obstacles: bool ``[N, H, W]``.
        agent: int64 ``[N, 2]``.
        goal: optional int64 ``[N, 2]``, only kept free of added obstacles.

    Returns:
        ``exact_rel``, ``phi_rel``, ``psi_rel``: float64 ``[N, max_distance]`` (column ``j``
        distance ``j + 1``; the mean over the chosen cells, NaN where none); ``num_cells`` and
        ``excluded``: int64 ``[max_distance]``; ``units``: float64 ``[N, 3]`` (exact, phi, psi).
    """
    reference = yardstick_reference(
        base_encoder,
        obstacles,
        agent,
        goal,
        max_distance=max_distance,
        cells_per_distance=cells_per_distance,
        gamma=gamma,
        action_reduction=action_reduction,
        seed=seed,
    )
    return yardstick_of(reference, encoder)


def _ring_means(values: torch.Tensor, ring: torch.Tensor, max_distance: int) -> torch.Tensor:
    """The mean of ``values`` per distance index ``ring`` (NaN where a distance has none)."""
    counts = torch.bincount(ring, minlength=max_distance)
    sums = torch.zeros(max_distance, dtype=torch.float64).index_add_(0, ring, values.double())
    return (sums / counts).masked_fill(counts == 0, math.nan)


def _pick_cells(grid, where, goal, max_distance: int, per_distance: int, gen) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ``per_distance`` random free non-goal cells at each L1 distance ``1..max_distance``
    from the agent: ``cells [K, 2]`` and ``ring [K]`` (distance - 1)."""
    free = (~grid).nonzero()
    dist = (free - where).abs().sum(-1)
    keep = dist > 0 if goal is None else (dist > 0) & (free != goal).any(-1)
    picks, ring = [], []
    for d in range(1, max_distance + 1):
        cand = free[keep & (dist == d)]
        pick = cand[torch.randperm(len(cand), generator=gen)[:per_distance]]
        picks.append(pick)
        ring += [d - 1] * len(pick)
    return torch.cat(picks), torch.tensor(ring, dtype=torch.int64)


def _exact_and_psi_attention(base_encoder, grid, where, cells, *, gamma, action_reduction, tol, batch_size):
    """The exact fixed point's and psi's attention to each of ``cells`` and their one-move units:
    ``((unit_exact, unit_psi), (exact [K], psi [K]))``. psi on map M and its own fixed point give
    the units (and a warm start for the cross solves)."""
    height, width = grid.shape
    mdp = _agent_mdp(grid, where)
    views = render_observation(grid.expand(len(mdp[0]), height, width), mdp[0], None)
    z_m = encode(base_encoder, views, batch_size=batch_size, autocast=False).cpu().double()
    c_m = torch.cdist(z_m, z_m, p=1)
    d_m = exact_cross_metric(
        mdp[1], mdp[1], c_m, gamma=gamma, action_reduction=action_reduction, tol=tol * float(c_m.max().clamp_min(1e-12))
    )
    neighbours = _one_move_cells(grid, where)
    near = mdp[3][neighbours[:, 0] * width + neighbours[:, 1]]
    units = (float(d_m[mdp[2], near].mean()), float(c_m[mdp[2], near].mean()))
    exact, z_added = _cross_attention(
        base_encoder,
        grid,
        where,
        cells,
        gamma=gamma,
        action_reduction=action_reduction,
        tol=tol,
        batch_size=batch_size,
        base=(mdp, z_m, d_m),
    )
    return units, (exact, (z_added - z_m[mdp[2]]).abs().sum(-1))


def _encoder_attention(encoder, grid, where, neighbours, cells, batch_size: int) -> tuple[float, torch.Tensor]:
    """An encoder's one-move unit (mean l1 gap to the agent's free neighbours) and its attention
    to each of ``cells`` (the gap to the state with that obstacle added): the state, its
    neighbours and the changed states go through one float32 pass."""
    height, width = grid.shape
    moved = render_observation(
        grid.expand(1 + len(neighbours), height, width), torch.cat((where.view(1, 2), neighbours)), None
    )
    added = render_observation(
        torch.stack([_with_obstacle(grid, c) for c in cells.tolist()]) if len(cells) else grid[:0],
        where.expand(len(cells), 2),
        None,
    )
    z = encode(encoder, torch.cat((moved, added)), batch_size=batch_size, autocast=False).cpu().double()
    gaps = (z[1:] - z[0]).abs().sum(-1)
    return float(gaps[: len(neighbours)].mean()), gaps[len(neighbours) :]


def _geometric_mean(values: torch.Tensor, floor: float) -> float:
    values = values[~values.isnan()]
    return math.nan if not len(values) else float(values.clamp_min(floor).log().mean().exp())


def summarise_yardstick(
    exact_rel: torch.Tensor,
    phi_rel: torch.Tensor,
    psi_rel: torch.Tensor | None = None,
    *,
    headline: tuple[int, int] = (1, 6),
    far: tuple[int, int] = (6, 8),
    floor: float = 1e-9,
) -> dict:
    """Aggregate :func:`fidelity_yardstick` over states (all geometric means).

    Args:
        exact_rel, phi_rel, psi_rel: ``[N, D]``, column ``j`` L1 distance ``j + 1``, NaN where
            a state has no cell at that distance.

    Keyword Args:
        headline: the distances (inclusive) over which ``worst_abs_log2`` is taken.
        far: the distances (inclusive) of ``*_far_near``.
        floor: zeros (an encoder blind to the obstacle) count as this, so a log exists.

    Returns:
        per distance (lists of length ``D``, None where no state has a cell there):
        ``ratio`` the geometric mean over states of ``phi_rel / exact_rel``, ``exact_rel``,
        ``phi_rel``, ``psi_rel`` the geometric means of each, ``states_per_distance``; and
        ``worst_abs_log2`` = max over the ``headline`` distances of ``|log2 ratio|`` (<= 1:
        phi within 2x of the exact metric everywhere) at ``worst_distance``;
        ``phi_far_near`` / ``exact_far_near``: the geometric mean over the ``far`` distances of
        the per-distance geometric mean, over that at distance 1.
    """
    exact_rel, phi_rel = exact_rel.double(), phi_rel.double()
    both = ~(exact_rel.isnan() | phi_rel.isnan())
    ratio = torch.where(
        both, phi_rel.clamp_min(floor) / exact_rel.clamp_min(floor), torch.tensor(math.nan, dtype=torch.float64)
    )
    series = {"ratio": ratio, "exact_rel": exact_rel, "phi_rel": phi_rel}
    if psi_rel is not None:
        series["psi_rel"] = psi_rel.double()
    per_distance = {k: [_geometric_mean(v[:, j], floor) for j in range(v.shape[1])] for k, v in series.items()}
    out: dict = {k: [None if math.isnan(x) else x for x in v] for k, v in per_distance.items()}
    out["states_per_distance"] = both.sum(0).tolist()
    lo, hi = headline
    logs = [
        (abs(math.log2(r)), j + 1)
        for j, r in enumerate(per_distance["ratio"])
        if lo <= j + 1 <= hi and not math.isnan(r)
    ]
    worst = max(logs, default=(math.nan, None))
    out["worst_abs_log2"] = None if math.isnan(worst[0]) else worst[0]
    out["worst_distance"] = worst[1]
    for kind in ("phi", "exact", "psi"):
        if f"{kind}_rel" not in per_distance:
            continue
        values = per_distance[f"{kind}_rel"]
        far_values = [v for j, v in enumerate(values) if far[0] <= j + 1 <= far[1] and not math.isnan(v)]
        ok = far_values and len(values) and not math.isnan(values[0]) and values[0] > 0
        out[f"{kind}_far_near"] = (
            (math.exp(sum(math.log(max(v, floor)) for v in far_values) / len(far_values)) / values[0]) if ok else None
        )
    return out
