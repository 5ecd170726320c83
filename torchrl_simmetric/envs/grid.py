"""Batched grid-world primitives shared by the Nav2D env, its layouts and its datasets.

Everything here works on whole batches of worlds at once, in pure torch, on any device:
``obstacles`` is a bool tensor ``[N, H, W]`` and cells are int64 ``[N, 2]`` (row, col).
"""

from __future__ import annotations

import math

import torch

#: Cell displacement of each Nav2D action: 0 = row+1, 1 = col+1, 2 = row-1, 3 = col-1.
ACTION_DELTAS = ((1, 0), (0, 1), (-1, 0), (0, -1))
NUM_ACTIONS = len(ACTION_DELTAS)


#: Widest grid the bitboard search supports (one int64 per row, sign bit unused).
MAX_GRID_SIZE = 62


def l1_distance_map(agent: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """int64 ``[N, H, W]``: every cell's L1 distance from ``agent`` ``[N, 2]`` (on its device)."""
    rows = torch.arange(height, device=agent.device).view(1, height, 1)
    cols = torch.arange(width, device=agent.device).view(1, 1, width)
    return (rows - agent[:, :1, None]).abs() + (cols - agent[:, 1:, None]).abs()


def unreachable_distance(height: int, width: int) -> int:
    """The distance given to cells with no path to the source."""
    return height * width


def distance_planes(obstacles: torch.Tensor, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched breadth-first search from ``source``, the result kept as bitboards.

    Every grid is searched at once: an iteration grows all frontiers by one step with a few
    integer operations on ``[N, H]`` rows (one int64 bitboard per row), so the cost is
    ``O(longest path)`` batched operations, not one Python search per grid. Distances are kept
    in binary, as bit planes, which is what makes a lookup at a few cells (the expert needs
    the agent's 4 neighbours) cheap without ever materialising a dense ``[N, H, W]`` field.

    Args:
        obstacles: bool ``[N, H, W]``, ``True`` where a cell is blocked; ``W <= 62``.
        source: int64 ``[N, 2]`` (row, col) of each grid's source cell.

    Returns:
        ``reached``: int64 ``[N, H]`` bitboard of the cells connected to the source;
        ``planes``: int64 ``[N, P, H]``, plane ``b`` the bitboard of cells whose distance has
        bit ``b`` set. Query them with :func:`distance_at`.
    """
    n, height, width = obstacles.shape
    if width > MAX_GRID_SIZE:
        raise ValueError(f"grids wider than {MAX_GRID_SIZE} cells are not supported, got {width}.")
    dev = obstacles.device
    column_bits = torch.ones(width, dtype=torch.int64, device=dev) << torch.arange(width, device=dev)
    free = ((~obstacles).to(torch.int64) * column_bits).sum(-1)  # [N, H]
    rows = torch.arange(n, device=dev)
    frontier = torch.zeros(n, height, dtype=torch.int64, device=dev)
    frontier[rows, source[:, 0]] = column_bits[source[:, 1]]
    frontier &= free
    unvisited = free ^ frontier
    planes = torch.zeros(n, (height * width).bit_length(), height, dtype=torch.int64, device=dev)
    for step in range(1, height * width):
        grown = (frontier << 1) | (frontier >> 1)  # bits pushed past column W-1 die in `unvisited`
        grown[:, 1:] |= frontier[:, :-1]
        grown[:, :-1] |= frontier[:, 1:]
        frontier = grown.bitwise_and_(unvisited)
        if not bool(frontier.any()):
            break
        unvisited ^= frontier
        for bit in range(step.bit_length()):
            if (step >> bit) & 1:
                planes[:, bit] |= frontier
    return free ^ unvisited, planes


def bitboard_contains(bits: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Whether each of ``cells`` (int64 ``[N, K, 2]`` or ``[N, 2]``) is set in the bitboards
    ``bits`` (int64 ``[N, H]``, bit ``c`` of row ``r`` is cell ``(r, c)``): bool ``[N, K]`` / ``[N]``."""
    flat = cells.dim() == 2
    cells = cells.unsqueeze(1) if flat else cells
    found = ((bits.gather(1, cells[..., 0]) >> cells[..., 1]) & 1).bool()
    return found.squeeze(1) if flat else found


def distance_at(reached: torch.Tensor, planes: torch.Tensor, cells: torch.Tensor, *, width: int) -> torch.Tensor:
    """Distances from :func:`distance_planes` at ``cells`` (int64 ``[N, K, 2]``): ``[N, K]``.

    Cells not connected to the source (and obstacles) get :func:`unreachable_distance`
    ``(H * width)``.
    """
    n, num_planes, height = planes.shape
    row, col = cells[..., 0], cells[..., 1]
    k = row.shape[1]
    bits = (planes.gather(2, row.unsqueeze(1).expand(n, num_planes, k)) >> col.unsqueeze(1)) & 1
    weights = torch.ones(num_planes, 1, dtype=torch.int64, device=planes.device) << torch.arange(
        num_planes, device=planes.device
    ).unsqueeze(-1)
    dist = (bits * weights).sum(1)
    connected = bitboard_contains(reached, cells)
    return torch.where(connected, dist, torch.full_like(dist, unreachable_distance(height, width)))


def bfs_distance(obstacles: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
    """Dense shortest-path distances from ``source``: int64 ``[N, H, W]``.

    Obstacles and cells with no path get :func:`unreachable_distance` ``(H * W)``. For a few
    cells per grid, :func:`distance_planes` + :func:`distance_at` are cheaper.
    """
    n, height, width = obstacles.shape
    reached, planes = distance_planes(obstacles, source)
    rr, cc = torch.meshgrid(
        torch.arange(height, device=obstacles.device), torch.arange(width, device=obstacles.device), indexing="ij"
    )
    cells = torch.stack((rr, cc), -1).reshape(1, height * width, 2).expand(n, -1, -1)
    return distance_at(reached, planes, cells, width=width).reshape(n, height, width)


def is_reachable(obstacles: torch.Tensor, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """bool ``[N]``: whether ``target`` can be reached from ``source`` in each grid."""
    reached, _ = distance_planes(obstacles, source)
    return bitboard_contains(reached, target)


def move(obstacles: torch.Tensor, cell: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Apply Nav2D actions: moves off the grid or into an obstacle leave the cell unchanged.

    Args:
        obstacles: bool ``[N, H, W]``.
        cell: int64 ``[N, 2]``.
        action: int64 ``[N]`` in ``[0, 4)``.
    """
    _, height, width = obstacles.shape
    deltas = torch.tensor(ACTION_DELTAS, dtype=cell.dtype, device=cell.device)
    target = cell + deltas[action]
    inside = (target >= 0).all(-1) & (target[:, 0] < height) & (target[:, 1] < width)
    safe = torch.where(inside.unsqueeze(-1), target, cell)
    rows = torch.arange(cell.shape[0], device=cell.device)
    blocked = obstacles[rows, safe[:, 0], safe[:, 1]]
    return torch.where((inside & ~blocked).unsqueeze(-1), target, cell)


def bounce_step(cells: torch.Tensor, direction: torch.Tensor, size: int) -> torch.Tensor:
    """One step of a distractor's random walk: ``cells`` int64 ``[..., 2]`` moved in
    ``direction`` ``[...]`` (an action index: :data:`ACTION_DELTAS`), a move off the
    ``size x size`` grid going the opposite way; obstacles do not stop it."""
    deltas = torch.tensor(ACTION_DELTAS, dtype=cells.dtype, device=cells.device)
    delta = deltas.index_select(0, direction.reshape(-1)).view(*direction.shape, 2)
    moved = cells + delta
    off = (moved < 0) | (moved >= size)
    return torch.where(off, cells - delta, moved)


def random_directions(shape: tuple[int, int], generator: torch.Generator | None, device) -> torch.Tensor:
    """Uniform directions in ``[0, 4)`` of shape ``[N, k]``, from 2-bit fields of one random
    int64 per 31 of them (a draw per direction costs more than the walk itself)."""
    n, k = shape
    bits = torch.randint(2**62, (n, -(-k // 31)), generator=generator, device=device)
    slot = torch.arange(k, device=device)
    return (bits.index_select(1, slot // 31) >> (2 * (slot % 31))) & 3


def draw_distractors(
    obs: torch.Tensor, cells: torch.Tensor | None, noise: float, generator: torch.Generator | None = None
) -> None:
    """Mark the distractor channel of observations in place: ``obs`` float32 ``[N, 4, H, W]``
    (contiguous, channel 3 all -1 on entry) gets +1 in channel 3 at ``cells`` int ``[N, k, 2]``
    and, for ``noise`` > 0, at each cell independently with probability ``noise``. The noise is
    drawn sparsely and exactly: a Poisson number of uniformly random cells at rate
    ``-log(1 - noise)`` per cell leaves each cell off with probability ``1 - noise``,
    independently of the others."""
    n, _, height, width = obs.shape
    plane = height * width
    flat = obs.view(-1)
    world = torch.arange(n, device=obs.device) * (4 * plane) + 3 * plane  # each world's channel 3
    if noise:
        rate = torch.tensor(-math.log1p(-float(noise)) * n * plane, dtype=torch.float64)
        hits = int(torch.poisson(rate, generator=generator))
        where = torch.randint(n * plane, (hits,), generator=generator, device=obs.device)
        flat.index_fill_(0, world.index_select(0, where // plane) + where % plane, 1.0)
    if cells is not None and cells.shape[1]:
        index = cells[..., 0].long() * width + cells[..., 1].long() + world.unsqueeze(1)
        flat.index_fill_(0, index.reshape(-1), 1.0)


def moved_cells(obstacles: torch.Tensor, cell: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """The agent one cell away: for each of ``cell`` ``[N, 2]``, the cell of a uniformly random
    action among those that move it (the cell itself where none does); int64 ``[N, 2]``."""
    cells = neighbour_cells(obstacles, cell)
    moves = (cells != cell.unsqueeze(1)).any(-1).float()
    moves[moves.sum(-1) == 0] = 1.0
    pick = torch.multinomial(moves, 1, generator=generator).squeeze(-1)
    return cells[torch.arange(len(cell), device=cell.device), pick]


def neighbour_cells(obstacles: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """The cell each of the 4 actions leads to from ``cell``: int64 ``[N, 4, 2]``."""
    return torch.stack([move(obstacles, cell, torch.full_like(cell[:, 0], action)) for action in range(NUM_ACTIONS)], 1)


def render_observation(
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    goal: torch.Tensor | None,
    distractors: torch.Tensor | None = None,
    noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The paper's Nav2D image: float32 ``[N, 3, H, W]`` in {-1, 1} (obstacles, agent, goal),
    ``[N, 4, H, W]`` with distractors (channel 3, see :func:`draw_distractors`).

    Args:
        obstacles: bool ``[N, H, W]``.
        agent: int ``[N, 2]`` agent cells.
        goal: int ``[N, 2]`` goal cells, or ``None`` for a masked goal channel (all -1, as in
            the offline datasets).
        distractors: int ``[N, k, 2]`` distractor cells (``None``: no distractor channel,
            unless ``noise`` > 0).
        noise: per-cell probability that the distractor channel is on.
        generator: of the noise.
    """
    n, height, width = obstacles.shape
    channels = 4 if (distractors is not None or noise) else 3
    out = torch.full((n, channels, height * width), -1.0, dtype=torch.float32, device=obstacles.device)
    out[:, 0] = obstacles.reshape(n, height * width).to(torch.float32) * 2 - 1
    ones = out.new_ones(n, 1)
    out[:, 1].scatter_(1, (agent[:, 0] * width + agent[:, 1]).long().unsqueeze(-1), ones)
    if goal is not None:
        out[:, 2].scatter_(1, (goal[:, 0] * width + goal[:, 1]).long().unsqueeze(-1), ones)
    out = out.view(n, channels, height, width)
    if channels == 4:
        draw_distractors(out, distractors, noise, generator)
    return out
