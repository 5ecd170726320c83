"""Nav2D layouts: how obstacles, start and goal are drawn at each reset.

A layout is a small object with a ``sample`` method; layouts live in an open registry so that
a user can add one without touching the env::

    from torchrl_simmetric.envs import Nav2DLayout, register_layout

    class Empty(Nav2DLayout):
        def sample(self, num, params, generator, device):
            ...  # return a LayoutSample

    register_layout("empty", Empty())
    env = Nav2DEnv(layout="empty")
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_simmetric.envs.grid import bitboard_contains, distance_planes

__all__ = [
    "Nav2DParams",
    "LayoutSample",
    "Nav2DLayout",
    "RandomLayout",
    "CorridorLayout",
    "register_layout",
    "get_layout",
    "available_layouts",
    "WorldPool",
]


@dataclass(frozen=True)
class Nav2DParams:
    """The geometry a layout is asked to honour (the env's constructor arguments)."""

    grid_size: int
    num_obstacles: int
    obstacle_diameter: int
    min_goal_dist: int


@dataclass
class LayoutSample:
    """One batch of drawn worlds.

    Attributes:
        obstacles: bool ``[N, H, W]``.
        start: int64 ``[N, 2]`` start cells (free).
        goal: int64 ``[N, 2]`` goal cells (free).
        valid: bool ``[N]``; ``False`` for draws the layout itself rejects (e.g. no free cell
            far enough from the start). The env redraws those, and, for layouts with
            ``requires_path``, also draws whose goal cannot be reached.
    """

    obstacles: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    valid: torch.Tensor


class Nav2DLayout:
    """Base class of a layout.

    Attributes:
        requires_path: if ``True`` (default) the env redraws every world whose goal cannot be
            reached from its start, so every reset has a path.
    """

    requires_path: bool = True

    def check(self, params: Nav2DParams) -> None:
        """Raise ``ValueError`` if ``params`` make this layout impossible (called once, at
        env construction)."""

    def max_obstacle_cells(self, params: Nav2DParams) -> int:
        """An upper bound on the obstacle cells of one drawn world (the point mass
        preallocates that many boxes). Default: every cell."""
        return params.grid_size**2

    def sample(self, num: int, params: Nav2DParams, generator: torch.Generator, device: torch.device) -> LayoutSample:
        raise NotImplementedError


def _uniform_cell(
    allowed: torch.Tensor, generator: torch.Generator, tries: int = 16
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw one cell uniformly among the ``True`` cells of each grid of ``allowed [N, H, W]``.

    Rejection sampling first: ``tries`` uniform candidate cells per grid, the first allowed
    one kept (the first accepted of i.i.d. uniform draws is uniform over the allowed set).
    The few grids where every candidate missed fall back to an exact draw over all cells.
    Returns the cells ``[N, 2]`` and whether a grid had any allowed cell ``[N]``.
    """
    n, height, width = allowed.shape
    flat = allowed.reshape(n, -1)
    candidates = torch.randint(0, height * width, (n, tries), generator=generator, device=allowed.device)
    ok = flat.gather(1, candidates)
    first = ok.to(torch.int8).argmax(-1, keepdim=True)
    index = candidates.gather(1, first).squeeze(-1)
    missed = (~ok.any(-1)).nonzero(as_tuple=True)[0]
    if len(missed):
        scores = torch.rand(len(missed), height * width, generator=generator, device=allowed.device)
        scores = torch.where(flat[missed], scores, torch.full_like(scores, -1.0))
        index[missed] = scores.argmax(-1)
    return torch.stack((index // width, index % width), -1), flat.any(-1)


def _l1_far(cell: torch.Tensor, height: int, width: int, min_dist: int) -> torch.Tensor:
    """bool ``[N, H, W]``: cells at L1 distance >= ``min_dist`` from ``cell``."""
    rows = torch.arange(height, device=cell.device).view(1, height, 1)
    cols = torch.arange(width, device=cell.device).view(1, 1, width)
    l1 = (rows - cell[:, 0].view(-1, 1, 1)).abs() + (cols - cell[:, 1].view(-1, 1, 1)).abs()
    return l1 >= min_dist


def scatter_squares(centres: torch.Tensor, diameter: int, height: int, width: int) -> torch.Tensor:
    """Paint ``diameter x diameter`` squares at ``centres [N, K, 2]`` into bool ``[N, H, W]``.

    A square covers rows ``c - diameter // 2 .. c - diameter // 2 + diameter - 1`` (same for
    columns), clipped at the border. With ``diameter=2`` this is exactly the footprint the
    authors' released code paints for its ``obstacle_diameter=1`` (``[c - 1, c + 1)``).
    """
    n = centres.shape[0]
    lo = diameter // 2
    cells = []
    for dr in range(diameter):
        for dc in range(diameter):
            cells.append(centres + torch.tensor([dr - lo, dc - lo], device=centres.device))
    cells = torch.cat(cells, 1)  # [N, K * d * d, 2]
    inside = (cells >= 0).all(-1) & (cells[..., 0] < height) & (cells[..., 1] < width)
    # Cells outside the grid go to one spare slot past the end, dropped afterwards.
    flat = torch.where(inside, cells[..., 0] * width + cells[..., 1], height * width)
    grid = torch.zeros(n, height * width + 1, dtype=torch.bool, device=centres.device)
    grid.scatter_(1, flat, True)
    return grid[:, :-1].reshape(n, height, width)


class RandomLayout(Nav2DLayout):
    """The paper's Nav2D layout (faithful to the authors' released code).

    ``num_obstacles`` square obstacles with centres drawn uniformly (they may overlap and may
    be clipped by the border), the start uniform over free cells, the goal uniform over free
    cells at L1 distance >= ``min_goal_dist`` from the start; the env redraws the whole world
    until the goal is reachable.
    """

    requires_path = True

    def check(self, params: Nav2DParams) -> None:
        cells = params.grid_size**2
        if params.num_obstacles * params.obstacle_diameter**2 > cells - 2:
            raise ValueError(
                f"num_obstacles={params.num_obstacles} obstacles of diameter "
                f"{params.obstacle_diameter} can cover {params.num_obstacles * params.obstacle_diameter**2} "
                f"cells, but a {params.grid_size}x{params.grid_size} grid has only {cells} and needs "
                "2 free cells for the start and the goal: lower num_obstacles or "
                "obstacle_diameter, or raise grid_size."
            )

    def max_obstacle_cells(self, params: Nav2DParams) -> int:
        return min(params.num_obstacles * params.obstacle_diameter**2, params.grid_size**2)

    def sample(self, num, params, generator, device):
        size = params.grid_size
        centres = torch.randint(0, size, (num, params.num_obstacles, 2), generator=generator, device=device)
        obstacles = scatter_squares(centres, params.obstacle_diameter, size, size)
        start, has_start = _uniform_cell(~obstacles, generator)
        goal_allowed = ~obstacles & _l1_far(start, size, size, params.min_goal_dist)
        goal, has_goal = _uniform_cell(goal_allowed, generator)
        return LayoutSample(obstacles, start, goal, has_start & has_goal)


class CorridorLayout(Nav2DLayout):
    """The agent stuck in a fixed one-cell-wide corridor (paper Fig. 4).

    The corridor is row ``grid_size // 2``, columns ``2 .. grid_size - 3``, walled on every
    side. The agent starts at its west end and the goal sits at its east end. Each reset draws,
    with equal probability, one of three corridor states:

    * ``clear``: nothing inside the corridor;
    * ``partly blocked``: one obstacle inside the corridor, ``k >= 2`` cells east of the
      agent, so the agent can still move ``k - 1`` cells (``k`` uniform, never the goal cell);
    * ``fully blocked``: an obstacle right next to the agent, which cannot move at all.

    The ``num_obstacles`` other obstacles fall uniformly outside the corridor, where the agent
    can never reach them. Because a blocked corridor cuts the goal off, this layout does not
    guarantee a path (``requires_path = False``); it is meant for analysis, not for RL.
    :meth:`block_distance` recovers the corridor state from an obstacle map.
    """

    requires_path = False
    CLEAR, PARTLY_BLOCKED, FULLY_BLOCKED = 0, 1, 2

    @staticmethod
    def geometry(grid_size: int) -> tuple[int, int, int]:
        """(row, first column, last column) of the corridor."""
        return grid_size // 2, 2, grid_size - 3

    def check(self, params: Nav2DParams) -> None:
        if params.grid_size < 8:
            raise ValueError(f"the corridor layout needs grid_size >= 8 (got {params.grid_size}): raise grid_size.")
        row, first, last = self.geometry(params.grid_size)
        if last - first < params.min_goal_dist:
            raise ValueError(
                f"the corridor layout puts the goal {last - first} cells from the start on a "
                f"{params.grid_size}x{params.grid_size} grid, less than min_goal_dist="
                f"{params.min_goal_dist}: lower min_goal_dist to <= {last - first} or raise grid_size."
            )
        structure = self._walls(params.grid_size) | self._corridor(params.grid_size)
        outside = params.grid_size**2 - int(structure.sum())
        if params.num_obstacles > outside:
            raise ValueError(
                f"num_obstacles={params.num_obstacles} exceeds the {outside} cells outside the "
                "corridor: lower num_obstacles."
            )

    def _corridor(self, size: int) -> torch.Tensor:
        row, first, last = self.geometry(size)
        mask = torch.zeros(size, size, dtype=torch.bool)
        mask[row, first : last + 1] = True
        return mask

    def _walls(self, size: int) -> torch.Tensor:
        row, first, last = self.geometry(size)
        mask = torch.zeros(size, size, dtype=torch.bool)
        mask[row - 1 : row + 2, first - 1 : last + 2] = True
        return mask & ~self._corridor(size)

    def sample(self, num, params, generator, device):
        size = params.grid_size
        row, first, last = self.geometry(size)
        walls = self._walls(size).to(device)
        corridor = self._corridor(size).to(device)
        outside = ~(walls | corridor)
        # Distractors: num_obstacles distinct cells outside the corridor structure.
        scores = torch.rand(num, size * size, generator=generator, device=device)
        scores = torch.where(outside.reshape(1, -1), scores, torch.full_like(scores, -1.0))
        picked = scores.topk(params.num_obstacles, -1).indices if params.num_obstacles else None
        obstacles = walls.expand(num, size, size).clone()
        if picked is not None:
            obstacles.view(num, -1).scatter_(1, picked, True)
        state = torch.randint(0, 3, (num,), generator=generator, device=device)
        length = last - first  # cells east of the agent inside the corridor
        # k < length keeps the block off the goal cell at the corridor's east end.
        k = torch.randint(2, length, (num,), generator=generator, device=device)
        k = torch.where(state == self.FULLY_BLOCKED, torch.ones_like(k), k)
        blocked = state != self.CLEAR
        rows = torch.arange(num, device=device)
        obstacles[rows[blocked], row, first + k[blocked]] = True
        start = torch.tensor([row, first], device=device).expand(num, 2).clone()
        goal = torch.tensor([row, last], device=device).expand(num, 2).clone()
        return LayoutSample(obstacles, start, goal, torch.ones(num, dtype=torch.bool, device=device))

    @classmethod
    def block_distance(cls, obstacles: torch.Tensor) -> torch.Tensor:
        """Cells the agent can move east before the first obstacle in the corridor, ``[N]``
        int64; ``-1`` when the corridor is clear (0 means fully blocked)."""
        size = obstacles.shape[-1]
        row, first, last = cls.geometry(size)
        inside = obstacles[:, row, first + 1 : last + 1]
        any_block = inside.any(-1)
        first_block = inside.to(torch.int64).argmax(-1)
        return torch.where(any_block, first_block, torch.full_like(first_block, -1))


_LAYOUTS: dict[str, Nav2DLayout] = {}


def register_layout(name: str, layout: Nav2DLayout, *, overwrite: bool = False) -> None:
    """Make ``layout`` available as ``Nav2DEnv(layout=name)``."""
    if not isinstance(layout, Nav2DLayout):
        raise TypeError(
            f"layout must be a Nav2DLayout instance, got {type(layout).__name__}: subclass "
            "torchrl_simmetric.envs.Nav2DLayout and pass an instance."
        )
    if name in _LAYOUTS and not overwrite:
        raise ValueError(f"a layout named {name!r} is already registered: pass overwrite=True to replace it.")
    _LAYOUTS[name] = layout


def get_layout(name: str) -> Nav2DLayout:
    try:
        return _LAYOUTS[name]
    except KeyError:
        raise ValueError(
            f"unknown Nav2D layout {name!r}: choose one of {available_layouts()}, or add yours "
            "with torchrl_simmetric.envs.register_layout(name, layout)."
        ) from None


def available_layouts() -> list[str]:
    return sorted(_LAYOUTS)


register_layout("random", RandomLayout())
register_layout("corridor", CorridorLayout())


class WorldPool:
    """Worlds drawn from a layout in seeded chunks, each with the goal's BFS distance field.

    Both envs (Nav2D and the point mass) draw their episodes' layouts from one of these.
    Worlds are drawn in chunks of at least ``chunk`` and handed out in order, so that the
    per-reset cost of drawing and path-checking stays small when worlds finish a few at a time;
    the sequence is fixed by the generator's seed. A draw the layout rejects, or (for layouts
    with ``requires_path``) one whose goal cannot be reached, is redrawn.

    :meth:`take` returns ``(obstacles [n, H, W], start [n, 2], goal [n, 2], reached, planes)``,
    the last two the goal's distance field (see :func:`~torchrl_simmetric.envs.grid.distance_planes`).
    """

    #: Redraws allowed per world before a layout is declared unable to produce solvable worlds.
    MAX_LAYOUT_TRIES = 1000

    def __init__(
        self, layout_name: str, params: Nav2DParams, generator: torch.Generator, device: torch.device, chunk: int = 256
    ):
        self.layout_name, self.layout, self.params = layout_name, get_layout(layout_name), params
        self.generator, self.device, self.chunk = generator, device, chunk
        self._pool = None

    def clear(self) -> None:
        """Forget the drawn worlds (after reseeding: they must not leak into the new stream)."""
        self._pool = None

    def draw(self, num: int) -> tuple[torch.Tensor, ...]:
        pending = torch.arange(num, device=self.device)
        out = None
        for _ in range(self.MAX_LAYOUT_TRIES):
            draw = self.layout.sample(len(pending), self.params, self.generator, self.device)
            reached, planes = distance_planes(draw.obstacles, draw.goal)
            ok = draw.valid
            if self.layout.requires_path:
                ok = ok & bitboard_contains(reached, draw.start)
            drawn = (draw.obstacles, draw.start, draw.goal, reached, planes)
            if out is None:
                out = tuple(t.new_zeros((num, *t.shape[1:])) for t in drawn)
            idx = pending[ok]
            for dst, src in zip(out, drawn):
                dst[idx] = src[ok]
            pending = pending[~ok]
            if len(pending) == 0:
                return out
        raise RuntimeError(
            f"layout {self.layout_name!r} produced no solvable world in {self.MAX_LAYOUT_TRIES} "
            f"draws with {self.params}: lower num_obstacles, obstacle_diameter or min_goal_dist."
        )

    def take(self, num: int) -> tuple[torch.Tensor, ...]:
        pool = self._pool
        if pool is None or len(pool[0]) < num:
            fresh = self.draw(max(num, self.chunk))
            pool = fresh if pool is None else tuple(torch.cat(pair) for pair in zip(pool, fresh))
        taken = tuple(t[:num] for t in pool)
        self._pool = tuple(t[num:] for t in pool)
        return taken
