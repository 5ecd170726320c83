"""EgocentricPointMassEnv: physics, rendering and expert invariants, checked independently."""

import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_simmetric.envs import EgocentricPointMassEnv, render_egocentric
from torchrl_simmetric.envs.point_mass import PALETTE, POINT_MASS_ACTIONS

SMALL = dict(grid_size=8, num_obstacles=8, min_goal_dist=4, max_steps=60, image_size=32, view_size=5.0)


def random_rollout(env, steps, seed):
    """Seeded uniform actions; returns the list of tensordicts ``[td_0, next_1, next_2, ...]``."""
    g = torch.Generator().manual_seed(seed)
    td = env.reset()
    out = [td]
    for _ in range(steps):
        td["action"] = torch.randint(0, env.NUM_ACTIONS, env.batch_size, generator=g)
        td = env.step(td)["next"]
        out.append(td)
    return out


def colour_mask(image, name):
    """bool [..., S, S]: pixels of ``image`` ([..., 3, S, S] uint8) with the colour ``name``."""
    colour = torch.tensor(PALETTE[name], dtype=torch.uint8).view(3, 1, 1)
    return (image == colour).all(-3)


@pytest.mark.parametrize("batch_size", [(), (16,)])
def test_specs(batch_size):
    check_env_specs(EgocentricPointMassEnv(**SMALL, batch_size=batch_size, seed=0))


def test_same_seed_same_rollout_and_other_seed_differs():
    a = random_rollout(EgocentricPointMassEnv(**SMALL, batch_size=(4,), seed=3), 30, seed=0)
    b = random_rollout(EgocentricPointMassEnv(**SMALL, batch_size=(4,), seed=3), 30, seed=0)
    c = random_rollout(EgocentricPointMassEnv(**SMALL, batch_size=(4,), seed=4), 30, seed=0)
    for x, y in zip(a, b):
        assert torch.equal(x["observation"], y["observation"])
        assert torch.equal(x["achieved_goal"], y["achieved_goal"])
    assert not torch.equal(a[0]["desired_goal"], c[0]["desired_goal"])


def box_distance(position, obstacles):
    """Distance from each position [N, 2] to the nearest obstacle cell's box (inf if none)."""
    out = torch.full((len(position),), math.inf)
    for n in range(len(position)):
        for r, c in obstacles[n].nonzero().tolist():
            dr = max(r - position[n, 0].item(), 0.0, position[n, 0].item() - (r + 1))
            dc = max(c - position[n, 1].item(), 0.0, position[n, 1].item() - (c + 1))
            out[n] = min(out[n].item(), math.hypot(dr, dc))
    return out


@pytest.mark.slow
def test_the_agent_never_passes_through_obstacles_or_walls():
    env = EgocentricPointMassEnv(**{**SMALL, "num_obstacles": 14}, batch_size=(8,), seed=1)
    radius, size = env.physics["agent_radius"], env.grid_size
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    closest = math.inf
    for step in range(200):
        # Long pushes in one direction, so that the agent hits things at speed.
        if step % 8 == 0:
            action = torch.randint(0, env.NUM_ACTIONS, (8,), generator=g)
        before = td["achieved_goal"].clone()
        td = env.step(td.set("action", action))["next"]
        position = td["achieved_goal"]
        assert (position - before).norm(dim=-1).max() < 0.5  # no jump that could skip a cell
        assert bool(((position > radius - 0.05) & (position < size - radius + 0.05)).all())
        closest = min(closest, box_distance(position, env._obstacles).min().item())
        assert closest > radius - 0.05, (step, closest)
        if bool(td["done"].any()):
            td = env.reset(td.set("_reset", td["done"]))
    assert closest < radius + 0.1  # the test did make the agent touch obstacles


def test_velocity_follows_the_chosen_acceleration():
    env = EgocentricPointMassEnv(
        grid_size=12, num_obstacles=0, min_goal_dist=1, max_steps=200, image_size=16, batch_size=(8,), seed=0
    )
    env.reset()
    # Put every agent in the middle, at rest, so that nothing is hit within a few steps.
    for i, data in enumerate(env._datas):
        data.qpos[:] = [6.0, 6.0]
        data.qvel[:] = 0.0
        env._qpos[i], env._qvel[i] = data.qpos, data.qvel
    actions = torch.arange(8)
    speeds = []
    for _ in range(3):
        td = env.step(env._output().set("action", actions))["next"]
        speeds.append(td["velocity"].norm(dim=-1))
    direction = torch.tensor(POINT_MASS_ACTIONS, dtype=torch.float32)
    cosine = torch.nn.functional.cosine_similarity(td["velocity"], direction, dim=-1)
    assert bool((cosine > 0.999).all()), cosine
    assert bool((speeds[1] > speeds[0]).all() and (speeds[2] > speeds[1]).all())
    moved = td["achieved_goal"] - 6.0
    assert bool((torch.nn.functional.cosine_similarity(moved, direction, dim=-1) > 0.999).all())
    # The opposite acceleration brakes: speed falls.
    opposite = torch.tensor([3, 2, 1, 0, 5, 4, 7, 6])
    assert torch.equal(direction[opposite], -direction)
    slower = env.step(td.set("action", opposite))["next"]["velocity"].norm(dim=-1)
    assert bool((slower < speeds[2]).all())


def test_terminated_exactly_within_the_goal_radius_and_the_reward_follows():
    env = EgocentricPointMassEnv(**SMALL, batch_size=(16,), seed=5)
    td = env.reset()
    seen_terminal = 0
    for _ in range(60):
        td["action"] = env.expert_action(td)
        nxt = env.step(td)["next"]
        goal = nxt["desired_goal"]
        assert torch.equal(goal - goal.floor(), torch.full_like(goal, 0.5))  # a free cell's centre
        assert not bool(env._obstacles[torch.arange(16), goal[:, 0].long(), goal[:, 1].long()].any())
        distance = (nxt["achieved_goal"] - goal).norm(dim=-1)
        terminated = nxt["terminated"].squeeze(-1)
        assert torch.equal(terminated, distance <= env.goal_radius)
        assert torch.equal(nxt["reward"].squeeze(-1), terminated.float() - 1.0)
        seen_terminal += int(terminated.sum())
        td = env.reset(nxt.set("_reset", nxt["done"])) if bool(nxt["done"].any()) else nxt
    assert seen_terminal > 0


def test_frames_are_stacked_oldest_first():
    env = EgocentricPointMassEnv(**SMALL, frame_stack=3, batch_size=(2,), seed=0)
    td = env.reset()
    assert td["observation"].shape == (2, 9, 32, 32)
    assert torch.equal(td["observation"][:, :3], td["observation"][:, 6:])  # at reset: copies
    nxt = env.step(td.set("action", torch.tensor([3, 2])))["next"]
    assert torch.equal(nxt["observation"][:, :6], td["observation"][:, 3:])


def test_render_centres_the_agent_points_the_line_at_the_goal_and_draws_the_layout():
    g = torch.Generator().manual_seed(0)
    n, size, s, view = 32, 8, 48, 5.0
    obstacles = torch.rand(n, size, size, generator=g) < 0.25
    position = torch.rand(n, 2, generator=g) * (size - 1) + 0.5
    goal = torch.rand(n, 2, generator=g) * (size - 1) + 0.5
    image = render_egocentric(obstacles, position, goal, image_size=s, view_size=view)
    plain = render_egocentric(obstacles, position, None, image_size=s, view_size=view)
    assert image.shape == (n, 3, s, s) and image.dtype == torch.uint8
    # The agent's disk is at the centre.
    agent = colour_mask(plain, "agent")
    rows, cols = torch.meshgrid(torch.arange(s), torch.arange(s), indexing="ij")
    for k in range(n):
        assert abs(rows[agent[k]].float().mean().item() - (s - 1) / 2) < 0.6
        assert abs(cols[agent[k]].float().mean().item() - (s - 1) / 2) < 0.6
    # The black line leaves the centre towards the goal, and only masked frames lack it.
    black = colour_mask(image, "line")
    assert not bool(colour_mask(plain, "line").any())
    pixel = view / s
    for k in range(n):
        i, j = black[k].nonzero(as_tuple=True)
        towards = goal[k] - position[k]
        direction = torch.stack((i.float() + 0.5 - s / 2, j.float() + 0.5 - s / 2), -1) * pixel
        far = direction.norm(dim=-1) > 2 * pixel
        if towards.norm() > 3 * pixel:
            assert bool(far.any())
            cos = torch.nn.functional.cosine_similarity(direction[far], towards.expand(int(far.sum()), 2), dim=-1)
            assert bool((cos > 0.9).all()), (k, cos.min())
    # Every floor pixel shows what the layout holds at that pixel's centre.
    for k in range(0, n, 4):
        for i in range(s):
            for j in range(s):
                r = position[k, 0].item() + (i + 0.5) * pixel - view / 2
                c = position[k, 1].item() + (j + 0.5) * pixel - view / 2
                if not (0 <= r < size and 0 <= c < size):
                    expected = "outside"
                else:
                    expected = "obstacle" if obstacles[k, int(r), int(c)] else "free"
                got = tuple(plain[k, :, i, j].tolist())
                if got != PALETTE["agent"]:
                    assert got == PALETTE[expected], (k, i, j, got, expected)


def test_goal_disk_drawn_where_the_goal_is():
    position = torch.tensor([[4.0, 4.0]])
    goal = torch.tensor([[5.2, 3.1]])
    s, view = 64, 6.0
    image = render_egocentric(torch.zeros(1, 8, 8, dtype=torch.bool), position, goal, image_size=s, view_size=view)
    disk = colour_mask(image, "goal")[0]
    i, j = disk.nonzero(as_tuple=True)
    pixel = view / s
    centre = torch.stack((i.float().mean(), j.float().mean())) + 0.5
    expected = (goal[0] - position[0] + view / 2) / pixel
    assert (centre - expected).abs().max() < 1.0
    area = disk.sum().item() * pixel**2
    assert abs(area - math.pi * 0.25) < 0.15  # radius 0.5 (minus the line's pixels)


def test_expert_reaches_the_goal_in_95_percent_of_random_episodes():
    env = EgocentricPointMassEnv(batch_size=(64,), image_size=16, seed=11)
    td = env.reset()
    finished = torch.zeros(64, dtype=torch.bool)
    success = torch.zeros(64, dtype=torch.bool)
    for _ in range(env.max_steps):
        td = env.step(td.set("action", env.expert_action(td)))["next"]
        success |= td["terminated"].squeeze(-1) & ~finished
        finished |= td["done"].squeeze(-1)
        if bool(finished.all()):
            break
    assert success.float().mean() >= 0.95, success.float().mean()


def test_bad_input_is_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="one-cell gap"):
        EgocentricPointMassEnv(agent_radius=0.6)
    with pytest.raises(ValueError, match="frame_stack must be an integer >= 1"):
        EgocentricPointMassEnv(frame_stack=0)
    env = EgocentricPointMassEnv(**SMALL, batch_size=(2,), seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match=r"actions must lie in \[0, 8\)"):
        env.step(td.set("action", torch.tensor([0, 8])))
    stale = td.clone()
    env.step(td.set("action", torch.tensor([3, 3])))
    with pytest.raises(ValueError, match="current state"):
        env.expert_action(stale)


def test_rollout_with_partial_resets_through_torchrl():
    env = EgocentricPointMassEnv(**{**SMALL, "max_steps": 10}, batch_size=(4,), seed=0)
    data = env.rollout(25, break_when_any_done=False)
    assert data.shape == (4, 25)
    truncated = data["next", "truncated"].squeeze(-1)
    terminated = data["next", "terminated"].squeeze(-1)
    # Every world's first episode ends by step 10: at the goal, or truncated at step 10.
    assert bool((truncated[:, 9] | terminated[:, :10].any(1)).all())
    # After every done, the next step starts a new episode at rest at a start cell's centre.
    done = data["next", "done"].squeeze(-1)
    for k, t in done[:, :-1].nonzero().tolist():
        start = data["achieved_goal"][k, t + 1]
        assert torch.allclose(start - start.floor(), torch.full((2,), 0.5), atol=1e-5)
        assert data["velocity"][k, t + 1].abs().max() == 0
        assert data["frame_positions"][k, t + 1].eq(start).all()
    np.testing.assert_array_equal(data["observation"].shape[-3:], (6, 32, 32))


def test_a_partial_reset_does_not_rewrite_the_last_step_output():
    env = EgocentricPointMassEnv(**SMALL, batch_size=(2,), seed=0)
    td = env.reset()
    nxt = env.step(td.set("action", torch.tensor([3, 3])))["next"]
    kept = nxt.clone()
    env.reset(nxt.clone().set("_reset", torch.tensor([[True], [False]])))
    assert (nxt == kept).all()


def test_mujoco_camera_shows_the_same_layout_as_the_rasteriser():
    import mujoco

    env = EgocentricPointMassEnv(**{**SMALL, "num_obstacles": 12}, frame_stack=1, batch_size=(6,), seed=4)
    try:
        mujoco.Renderer(env._model, 8, 8).close()
    except Exception as err:  # no OpenGL context on this machine
        pytest.skip(f"MuJoCo cannot make an OpenGL context here: {err}")
    td = env.reset()
    for _ in range(6):  # moving agents: the camera must follow the physics' current positions
        td = env.step(td.set("action", torch.tensor([1, 2, 3, 4, 6, 7])))["next"]
    camera = env.render_mujoco()
    ours = td["observation"]
    assert camera.shape == ours.shape and camera.dtype == torch.uint8
    for name in ("obstacle", "free", "outside"):
        a, b = colour_mask(camera, name), colour_mask(ours, name)
        iou = (a & b).sum() / (a | b).sum().clamp_min(1)
        assert iou > 0.9, (name, iou)
    # The agent at the centre in both (the goal line crosses it).
    rows = torch.arange(32).view(1, 32, 1).expand(6, 32, 32)
    for image in (camera, ours):
        agent = colour_mask(image, "agent")
        assert bool(agent.any(-1).any(-1).all())
        centre_row = (rows * agent).sum((1, 2)) / agent.sum((1, 2))
        assert bool(((centre_row - 15.5).abs() < 1.5).all()), centre_row
