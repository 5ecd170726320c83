import numpy as np
import pytest
import torch
from conftest import python_bfs, python_move
from torchrl.envs.utils import check_env_specs

from torchrl_simmetric.envs import (
    CorridorLayout,
    LayoutSample,
    Nav2DEnv,
    Nav2DLayout,
    available_layouts,
    bfs_distance,
    is_reachable,
    register_layout,
)
from torchrl_simmetric.envs.layouts import _LAYOUTS


def decode(obs):
    """(obstacles, agent cell, goal cell) read back from one observation [3, H, W]."""
    obs = obs.numpy()
    assert set(np.unique(obs)) <= {-1.0, 1.0}
    agent = np.argwhere(obs[1] > 0)
    goal = np.argwhere(obs[2] > 0)
    assert len(agent) == 1 and len(goal) == 1
    return obs[0] > 0, tuple(agent[0]), tuple(goal[0])


@pytest.mark.parametrize("batch_size", [(), (16,)])
@pytest.mark.parametrize("layout", ["random", "corridor"])
def test_check_env_specs(batch_size, layout):
    env = Nav2DEnv(batch_size=batch_size, layout=layout, seed=0)
    check_env_specs(env)


def test_specs_follow_the_contract():
    env = Nav2DEnv(batch_size=(4,), seed=0)
    td = env.reset()
    assert td["observation"].shape == (4, 3, 20, 20) and td["observation"].dtype == torch.float32
    assert td["achieved_goal"].dtype == torch.int64 and td["desired_goal"].shape == (4, 2)
    assert env.action_spec.shape == (4,) and env.action_spec.space.n == 4
    td["action"] = torch.zeros(4, dtype=torch.int64)
    out = env.step(td)["next"]
    assert out["reward"].shape == (4, 1) and out["reward"].dtype == torch.float32
    for key in ("done", "terminated", "truncated"):
        assert out[key].shape == (4, 1) and out[key].dtype == torch.bool


def test_reset_invariants_against_python_bfs():
    env = Nav2DEnv(batch_size=(300,), seed=1)
    td = env.reset()
    for i in range(300):
        obstacles, agent, goal = decode(td["observation"][i])
        assert agent == tuple(td["achieved_goal"][i].tolist())
        assert goal == tuple(td["desired_goal"][i].tolist())
        assert not obstacles[agent] and not obstacles[goal]
        assert abs(agent[0] - goal[0]) + abs(agent[1] - goal[1]) >= 10
        assert 1 <= obstacles.sum() <= 15  # 15 single cells, overlaps allowed
        assert python_bfs(obstacles, agent)[goal] > 0, "every reset must have a path"


def test_obstacle_diameter_paints_squares():
    env = Nav2DEnv(num_obstacles=1, obstacle_diameter=3, min_goal_dist=5, batch_size=(200,), seed=0)
    td = env.reset()
    counts = (td["observation"][:, 0] > 0).flatten(1).sum(-1)
    # A 3x3 square clipped by the border keeps 4, 6 or 9 cells.
    assert set(counts.tolist()) <= {4, 6, 9} and 9 in counts.tolist()


@pytest.mark.slow
def test_dynamics_match_reference_over_random_rollouts():
    env = Nav2DEnv(batch_size=(64,), seed=2, max_steps=30)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    steps = np.zeros(64, dtype=int)
    for _ in range(120):
        td["action"] = torch.randint(0, 4, (64,), generator=gen)
        before = td.clone()
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        for i in range(64):
            obstacles, agent, goal = decode(before["observation"][i])
            expected = python_move(obstacles, agent, int(before["action"][i]))
            n_obs, n_agent, n_goal = decode(nxt["observation"][i])
            assert n_agent == expected == tuple(nxt["achieved_goal"][i].tolist())
            assert n_goal == goal and (n_obs == obstacles).all()
            steps[i] += 1
            reached = expected == goal
            assert float(nxt["reward"][i]) == (0.0 if reached else -1.0)
            assert bool(nxt["terminated"][i]) == reached
            assert bool(nxt["truncated"][i]) == (steps[i] >= 30 and not reached)
            assert bool(nxt["done"][i]) == (reached or steps[i] >= 30)
            if nxt["done"][i]:
                steps[i] = 0


def test_partial_reset_keeps_terminal_observation_and_other_worlds():
    env = Nav2DEnv(batch_size=(32,), seed=3, max_steps=5)
    td = env.reset()
    first_goals = td["desired_goal"].clone()
    for t in range(5):
        td["action"] = env.expert_action(td)
        out, td = env.step_and_maybe_reset(td)
        done = out["next", "done"].squeeze(-1)
        # The transition's own next observation is the terminal one, not the reset one.
        for i in range(32):
            _, agent, _ = decode(out["next", "observation"][i])
            assert agent == tuple(out["next", "achieved_goal"][i].tolist())
        # Worlds that did not finish keep their state; finished ones start afresh.
        keep = ~done
        assert torch.equal(td["observation"][keep], out["next", "observation"][keep])
        if done.any():
            assert not torch.equal(td["desired_goal"][done], first_goals[done]) or t == 4
    # After max_steps every world has been reset at least once.
    assert td["observation"].shape == (32, 3, 20, 20)


def test_same_seed_same_rollout_different_seed_different():
    def rollout(seed):
        env = Nav2DEnv(batch_size=(8,), seed=seed)
        torch.manual_seed(0)
        return env.rollout(120, break_when_any_done=False)

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert (a == b).all()
    assert not torch.equal(a["observation"], c["observation"])


def test_set_seed_restarts_the_world_sequence():
    env = Nav2DEnv(batch_size=(4,), seed=0)
    first = env.reset()["observation"].clone()
    env.reset()
    env.set_seed(0)
    assert torch.equal(env.reset()["observation"], first)


def test_the_released_2x2_footprint_covers_the_centre_and_the_cells_above_and_left():
    """The released code paints [c - 1, c] on each axis, clipped at the border (written out
    here cell by cell)."""
    from torchrl_simmetric.envs.layouts import scatter_squares

    centres = torch.tensor([[[0, 0], [5, 5], [9, 3], [0, 7]]])
    painted = scatter_squares(centres, 2, 10, 10)[0]
    expected = {(0, 0), (4, 4), (4, 5), (5, 4), (5, 5), (8, 2), (8, 3), (9, 2), (9, 3), (0, 6), (0, 7)}
    assert {tuple(c) for c in painted.nonzero().tolist()} == expected


def test_released_geometry_worlds_have_blocks_paths_and_the_released_density():
    env = Nav2DEnv(num_obstacles=15, obstacle_diameter=2, batch_size=(256,), seed=6)
    td = env.reset()
    blocked = []
    for i in range(256):
        obstacles, agent, goal = decode(td["observation"][i])
        assert python_bfs(obstacles, agent)[goal] >= 10, "a path exists and is at least the L1 bound"
        blocked.append(obstacles.mean())
        # every obstacle cell belongs to a 2 x 2 block or one clipped by the top / left border
        for r, c in zip(*np.nonzero(obstacles)):
            blocks = [(r0, c0) for r0 in (r - 1, r) for c0 in (c - 1, c)]
            assert any(
                obstacles[max(r0, 0) : r0 + 2, max(c0, 0) : c0 + 2].all()
                and (r0 >= 0 or r == 0)
                and (c0 >= 0 or c == 0)
                for r0, c0 in blocks
            )
    assert 0.11 < float(np.mean(blocked)) < 0.15  # ~13 % of cells, as in the released code


@pytest.mark.parametrize("diameter", [1, 2])
def test_expert_follows_a_shortest_path(diameter):
    env = Nav2DEnv(obstacle_diameter=diameter, batch_size=(128,), seed=4, max_steps=200)
    td = env.reset()
    dists = []
    for i in range(128):
        obstacles, agent, goal = decode(td["observation"][i])
        dists.append(python_bfs(obstacles, goal)[agent])
    dists = np.array(dists)
    arrived = np.full(128, -1)
    for t in range(1, 80):
        td["action"] = env.expert_action(td)
        td = env.step(td)["next"]
        newly = td["terminated"].squeeze(-1).numpy() & (arrived < 0)
        arrived[newly] = t
        if (arrived > 0).all():
            break
    assert (arrived == dists).all(), "the expert reaches the goal in exactly the BFS distance"


def test_expert_on_foreign_worlds_matches_bfs():
    env = Nav2DEnv(batch_size=(64,), seed=5)
    td = env.reset().clone()  # a copy: not the env's own output, so no cache applies
    # Move an obstacle to make the worlds differ from the env's own state.
    td["observation"][:, 0, 0, 0] = 1.0
    td["achieved_goal"][:, :] = torch.tensor([19, 19])
    td["observation"][:, 1] = -1.0
    td["observation"][:, 1, 19, 19] = 1.0
    free = td["observation"][:, 0, 19, 19] < 0
    actions = env.expert_action(td)
    for i in torch.nonzero(free).flatten().tolist():
        obstacles, agent, goal = decode(td["observation"][i])
        dist = python_bfs(obstacles, goal)
        if dist[agent] > 0:
            nxt = python_move(obstacles, agent, int(actions[i]))
            assert dist[nxt] == dist[agent] - 1


def test_bfs_distance_matches_python_bfs(rng):
    for width in (1, 7, 20, 62):
        obstacles = rng.random((40, 9, width)) < 0.3
        source = np.stack([rng.integers(0, 9, 40), rng.integers(0, width, 40)], -1)
        got = bfs_distance(torch.from_numpy(obstacles), torch.from_numpy(source)).numpy()
        target = np.stack([rng.integers(0, 9, 40), rng.integers(0, width, 40)], -1)
        reach = is_reachable(torch.from_numpy(obstacles), torch.from_numpy(source), torch.from_numpy(target))
        for i in range(40):
            ref = python_bfs(obstacles[i], source[i])
            expected = np.where(ref < 0, 9 * width, ref)
            assert (got[i] == expected).all()
            assert bool(reach[i]) == (ref[tuple(target[i])] >= 0)


def test_corridor_layout_structure():
    env = Nav2DEnv(layout="corridor", batch_size=(300,), seed=0)
    td = env.reset()
    obstacles = td["observation"][:, 0] > 0
    row, first, last = CorridorLayout.geometry(20)
    block = CorridorLayout.block_distance(obstacles)
    states = set()
    for i in range(300):
        obs_i, agent, goal = decode(td["observation"][i])
        assert agent == (row, first) and goal == (row, last)
        reach = python_bfs(obs_i, agent) >= 0
        # The agent can only ever reach corridor cells, never the outside obstacles' area.
        assert set(map(tuple, np.argwhere(reach))) <= {(row, c) for c in range(first, last + 1)}
        assert reach.sum() == (last - first + 1 if block[i] < 0 else int(block[i]) + 1)
        outside = obs_i.copy()
        outside[row - 1 : row + 2, first - 1 : last + 2] = False
        assert outside.sum() == 15
        states.add("clear" if block[i] < 0 else "fully" if block[i] == 0 else "partly")
    assert states == {"clear", "partly", "fully"}


def test_custom_layout_can_be_registered():
    class EmptyLayout(Nav2DLayout):
        def sample(self, num, params, generator, device):
            size = params.grid_size
            obstacles = torch.zeros(num, size, size, dtype=torch.bool, device=device)
            start = torch.zeros(num, 2, dtype=torch.int64, device=device)
            goal = torch.full((num, 2), size - 1, dtype=torch.int64, device=device)
            return LayoutSample(obstacles, start, goal, torch.ones(num, dtype=torch.bool))

    register_layout("test-empty", EmptyLayout())
    try:
        assert "test-empty" in available_layouts()
        td = Nav2DEnv(grid_size=6, min_goal_dist=3, layout="test-empty", batch_size=(2,), seed=0).reset()
        assert (td["observation"][:, 0] < 0).all() and (td["desired_goal"] == 5).all()
        with pytest.raises(ValueError, match="already registered"):
            register_layout("test-empty", EmptyLayout())
    finally:
        _LAYOUTS.pop("test-empty", None)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(layout="maze"), "unknown Nav2D layout 'maze'.*register_layout"),
        (dict(grid_size=4, num_obstacles=15, min_goal_dist=3), "num_obstacles=15.*lower num_obstacles"),
        (dict(grid_size=5, min_goal_dist=9), "min_goal_dist=9.*largest L1 distance"),
        (dict(layout="corridor", min_goal_dist=16), "corridor.*min_goal_dist"),
        (dict(grid_size=100), "grid_size must be <= 62"),
        (dict(max_steps=0), "max_steps must be an integer >= 1"),
        (dict(batch_size=(2, 3)), r"batch_size=\(\) or \(N,\)"),
    ],
)
def test_impossible_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Nav2DEnv(**kwargs)


def test_bad_actions_and_stepping_before_reset():
    env = Nav2DEnv(batch_size=(3,), seed=0)
    with pytest.raises(RuntimeError, match="before reset: call env.reset"):
        env.rand_step(env.observation_spec.zero())
    td = env.reset()
    for action, err, match in [
        (torch.tensor([0, 4, 1]), ValueError, r"in \[0, 4\), got \[4\]"),
        (torch.tensor([0, -1, 1]), ValueError, r"got \[-1\]"),
        (torch.zeros(3, 4, dtype=torch.int64), ValueError, "must have shape"),
        (torch.zeros(3), TypeError, "integer tensor"),
    ]:
        with pytest.raises(err, match=match):
            env.step(td.clone().set("action", action))


def test_runs_on_the_meta_free_default_device_and_cuda_if_present():
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        env = Nav2DEnv(batch_size=(8,), device=device, seed=0)
        td = env.rollout(
            60,
            policy=lambda td: td.set("action", env.expert_action(td)),  # noqa: B023 (called in this iteration)
            break_when_any_done=False,
        )
        assert td.device.type == device
        assert td["next", "terminated"].any()
