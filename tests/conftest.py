"""Independent reference implementations the tests compare the library against."""

from __future__ import annotations

import os
from collections import deque

# MuJoCo picks its OpenGL backend when imported: headless EGL, for the camera test (which is
# skipped where no context can be made).
os.environ.setdefault("MUJOCO_GL", "egl")
# Under pytest-xdist each worker gets its share of the cores (torch reads this when first
# imported, and the recipes the tests start inherit it), so that the workers do not oversubscribe.
if os.environ.get("PYTEST_XDIST_WORKER") and "OMP_NUM_THREADS" not in os.environ:
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))

import numpy as np
import pytest

# Displacements written out again here (not imported) so that a wrong table in the library
# cannot make the tests agree with it: 0 = row+1, 1 = col+1, 2 = row-1, 3 = col-1.
DELTAS = [(1, 0), (0, 1), (-1, 0), (0, -1)]


def python_bfs(obstacles: np.ndarray, source) -> np.ndarray:
    """Plain queue-based BFS on one grid; unreachable cells (and obstacles) get -1."""
    height, width = obstacles.shape
    dist = np.full((height, width), -1, dtype=np.int64)
    sr, sc = int(source[0]), int(source[1])
    if obstacles[sr, sc]:
        return dist
    dist[sr, sc] = 0
    queue = deque([(sr, sc)])
    while queue:
        r, c = queue.popleft()
        for dr, dc in DELTAS:
            nr, nc = r + dr, c + dc
            if 0 <= nr < height and 0 <= nc < width and not obstacles[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def python_move(obstacles: np.ndarray, cell, action: int) -> tuple[int, int]:
    height, width = obstacles.shape
    r, c = int(cell[0]) + DELTAS[action][0], int(cell[1]) + DELTAS[action][1]
    if 0 <= r < height and 0 <= c < width and not obstacles[r, c]:
        return r, c
    return int(cell[0]), int(cell[1])


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def tiny_reproduce_settings(out_dir, **changes):
    """A ``ReproduceSettings`` of one init and one seed in ``out_dir`` (the fields a test does
    not change at their plain values)."""
    from torchrl_simmetric.config import ReproduceSettings

    fields = dict(
        out_dir=out_dir,
        preset="default",
        env_name="nav2d",
        common=(),
        seed=0,
        progress=False,
        inits=("none",),
        seeds=(0,),
        launcher="joblib",
        n_jobs=1,
        pretrain_overrides=(),
        dqn_overrides=(),
        config_yaml="{}\n",
    )
    return ReproduceSettings(**{**fields, **changes})
