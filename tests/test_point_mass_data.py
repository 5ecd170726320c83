"""Point-mass datasets: the compact records render back the env's own images; recipe + loader."""

import json
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_simmetric.data import PointMassCodec, load_dataset
from torchrl_simmetric.envs import EgocentricPointMassEnv
from torchrl_simmetric.envs.point_mass import PALETTE

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(grid_size=8, num_obstacles=8, min_goal_dist=4, max_steps=40, image_size=32, view_size=5.0)


def colour_mask(image, name):
    colour = torch.tensor(PALETTE[name], dtype=torch.uint8).view(3, 1, 1)
    return (image == colour).all(-3)


def test_records_decode_to_the_env_observations():
    env = EgocentricPointMassEnv(**SMALL, batch_size=(8,), seed=2)
    data = env.rollout(50, break_when_any_done=False).reshape(-1)
    codec = PointMassCodec(SMALL)
    # Episode ids as the collector numbers them: a new id after every done, per world.
    done = data["next", "done"].reshape(8, 50)
    episode = (torch.cumsum(done.long(), 1) - done.long() + torch.arange(8).unsqueeze(1) * 100).reshape(-1)
    ids, index = episode.unique(return_inverse=True)
    first = torch.stack([(index == i).nonzero()[0, 0] for i in range(len(ids))])
    records = codec.transition_record(data, index)
    assert sum(v.element_size() * v[0].numel() for v in records.values(True, True)) <= 64  # bytes/transition
    episodes = codec.episode_record(data[first])
    decoder = codec.decoder(episodes)
    decoder.show_goal = True  # the env's own observations show the goal
    out = decoder(records)
    for key in ("observation", ("next", "observation")):
        same = (out[key] == data[key]).float().mean()
        assert same > 0.999, (key, same)  # positions are stored to 1/512 of a cell
    assert torch.allclose(out["achieved_goal"], data["achieved_goal"], atol=1 / 1024)
    assert torch.equal(out["action"], data["action"])
    assert torch.equal(out["next", "terminated"], data["next", "terminated"])
    assert torch.equal(out["next", "reward"], data["next", "reward"])
    assert torch.allclose(out["velocity"], data["velocity"], rtol=1e-2, atol=1e-2)


@pytest.mark.slow
def test_collect_recipe_and_load_dataset(tmp_path):
    out = tmp_path / "pm"
    overrides = [f"env.{k}={v}" for k, v in SMALL.items()]
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "collect.py"),
            "env=point_mass",
            "num_transitions=3000",
            "num_envs=16",
            "frames_per_batch=512",
            f"out_dir={out}",
            "progress=false",
            *overrides,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["env"]["name"] == "point_mass" and meta["collection"]["epsilon"] == 0.2  # the paper's
    assert meta["num_transitions"] == 3000
    rb = load_dataset(out, batch_size=64)
    batch = rb.sample()
    assert batch["observation"].shape == (64, 6, 32, 32) and batch["observation"].dtype == torch.uint8
    # Goal masked: neither the goal disk nor the goal line in any stored frame.
    for key in ("observation", ("next", "observation")):
        frames = batch[key].reshape(64, 2, 3, 32, 32)
        assert not bool(colour_mask(frames, "goal").any()) and not bool(colour_mask(frames, "line").any())
        assert bool(colour_mask(frames, "agent").any())
    # Stacking: the next observation's first frame is the observation's last one.
    assert torch.equal(batch["next", "observation"][:, :3], batch["observation"][:, 3:])
    assert set(batch["action"].unique().tolist()) <= set(range(8))


@pytest.mark.slow
def test_pretraining_runs_on_the_point_mass(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchrl_simmetric import load_encoder

    overrides = [
        "env=point_mass",
        *(f"env.{k}={v}" for k, v in SMALL.items()),
        "num_transitions=1500",
        "num_envs=16",
        "frames_per_batch=256",
        "batch_size=16",
        "single_step.steps=6",
        "multi_step.steps=6",
        "encoder.latent_dim=24",
        "encoder.hidden_channels=[8,8,8,8,8,8]",
        "log_every=3",
        "checkpoint_every=3",
        "progress=false",
        "analysis.num_states=3",
        f"out_dir={tmp_path / 'run'}",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("pretrain", overrides=overrides)
    assert len(cfg.encoder.kernel_sizes) == 7  # the point mass's deeper encoder (paper A.2)
    summary = runpy.run_path(str(ROOT / "recipes" / "pretrain.py"))["pretrain_and_analyse"](cfg)  # as the recipe does
    assert summary["env"]["name"] == "point_mass"
    phi = load_encoder(tmp_path / "run", "multi_step")
    frames = load_dataset(tmp_path / "run" / "dataset", batch_size=4).sample()["observation"]
    assert phi(frames).shape == (4, 24)
    assert (tmp_path / "run" / "figure5.png").exists()  # Fig. 5, drawn at the end of the run
    assert set(summary["analysis"]["towards_share"]) == {"single_step", "multi_step"}
    assert set(summary["analysis"]["latent_spread"]) == {"single_step", "multi_step"}


def test_hindsight_replay_on_the_point_mass_relabels_goal_reward_termination_and_image():
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage

    from torchrl_simmetric.data import GoalReplayBuffer, make_expert_policy

    env = EgocentricPointMassEnv(**SMALL, batch_size=(4,), seed=0)
    collector = Collector(
        env,
        make_expert_policy(env, 0.3),
        frames_per_batch=4 * 40,
        total_frames=4 * 40 * 3,
        auto_register_policy_transforms=False,
    )
    rb = GoalReplayBuffer(
        LazyTensorStorage(5000),
        env_name="point_mass",
        env_kwargs=env.constructor_kwargs,
        strategy="final",
        her_ratio=1.0,
    )
    for batch in collector:
        rb.extend_episodes(batch)
    collector.shutdown()
    assert len(rb) > 0
    torch.manual_seed(0)
    sample = rb.sample(256)
    distance = (sample["next", "achieved_goal"] - sample["desired_goal"]).norm(dim=-1)
    # Terminated (and the reward) follow the relabelled goal, within the radius (away from its
    # edge, where float32 positions decide either way: seen at 0.5003 with radius 0.5).
    clear = (distance - env.goal_radius).abs() > 1e-3
    assert torch.equal(sample["next", "terminated"].squeeze(-1)[clear], (distance <= env.goal_radius)[clear])
    assert torch.equal(sample["next", "reward"].squeeze(-1), sample["next", "terminated"].squeeze(-1).float() - 1)
    assert bool(sample["next", "terminated"].any())
    # The image shows the relabelled goal: the goal line points at it.
    frame = sample["observation"][:, 3:]
    black = colour_mask(frame, "line")
    s = frame.shape[-1]
    for k in range(0, 256, 16):
        towards = sample["desired_goal"][k] - sample["achieved_goal"][k]
        i, j = black[k].nonzero(as_tuple=True)
        offsets = torch.stack((i.float() + 0.5 - s / 2, j.float() + 0.5 - s / 2), -1)
        far = offsets.norm(dim=-1) > 3
        if towards.norm() > 0.5 and bool(far.any()):
            cos = torch.nn.functional.cosine_similarity(offsets[far], towards.expand(int(far.sum()), 2), dim=-1)
            assert bool((cos > 0.9).all())


@pytest.mark.slow
def test_dqn_recipe_runs_on_the_point_mass(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchrl_simmetric.config import run_dqn_her_from_config

    overrides = [
        "env=point_mass",
        *(f"env.{k}={v}" for k, v in SMALL.items()),
        "encoder.latent_dim=16",
        "encoder.hidden_channels=[8,8,8,8,8,8]",
        "total_steps=80",
        "warmup_steps=40",
        "eval.every=40",
        "eval.episodes=2",
        "collector.num_envs=2",
        "collector.steps_per_batch=4",
        "progress=false",
        f"out_dir={tmp_path / 'dqn'}",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("dqn_her", overrides=overrides)
    summary = run_dqn_her_from_config(cfg)
    assert summary["env_steps"] >= 80 and 0.0 <= summary["eval_success_rate"] <= 1.0


def _rollout(n, steps, seed, actions_seed=0):
    env = EgocentricPointMassEnv(**SMALL, batch_size=(n,), seed=seed)
    td = env.reset()
    g = torch.Generator().manual_seed(actions_seed)
    for _ in range(steps):
        td["action"] = torch.randint(8, (n,), generator=g)
        _, td = env.step_and_maybe_reset(td)
    return env, td


def test_successor_states_equal_the_env_step_for_every_action():
    """MuJoCo run from a state for each action gives what the env's own step gives, against
    walls and obstacles too (agents after random steps: many touch them)."""
    n = 32
    env, td = _rollout(n, 8, seed=4)
    pos, vel = env.successor_states(td["layout"], td["achieved_goal"], td["velocity"])
    assert pos.shape == vel.shape == (n, 8, 2)
    for a in range(8):
        twin, state = _rollout(n, 8, seed=4)  # the same arenas and states, stepped with action a
        out = twin.step(state.set("action", torch.full((n,), a)))["next"]
        assert torch.allclose(pos[:, a], out["achieved_goal"], atol=1e-5), a
        assert torch.allclose(vel[:, a], out["velocity"], atol=1e-4), a
    # some successors were stopped by a wall or an obstacle: slower than free motion would give
    free_speed = vel.norm(dim=-1).amax()
    assert bool((vel.norm(dim=-1) < 0.5 * free_speed).any())


def test_decoder_renders_successors_from_the_stored_state():
    n = 16
    env, td = _rollout(n, 6, seed=6)
    codec = PointMassCodec(SMALL)
    records = codec.transition_record(
        td.set("action", torch.zeros(n, dtype=torch.int64)).set(
            "next",
            td.select("achieved_goal", "velocity", "layout")
            .clone()
            .update(
                {
                    "reward": torch.zeros(n, 1),
                    "done": torch.zeros(n, 1, dtype=torch.bool),
                    "terminated": torch.zeros(n, 1, dtype=torch.bool),
                    "truncated": torch.zeros(n, 1, dtype=torch.bool),
                }
            ),
        ),
        torch.arange(n),
    )
    episodes = codec.episode_record(td)
    batch = codec.decoder(episodes, successors=True)(records)
    succ = batch["successors", "observation"]
    assert succ.shape == (n, 8, *td["observation"].shape[1:]) and succ.dtype == torch.uint8
    for a in (0, 4):
        twin, state = _rollout(n, 6, seed=6)
        out = twin.step(state.set("action", torch.full((n,), a)))["next"]
        # from the stored state (1/512 cell, float16 velocity): positions within a few 1/512
        assert torch.allclose(batch["successors", "achieved_goal"][:, a], out["achieved_goal"], atol=0.02), a
        # the frames are the masked-goal renders of those states: the old frame, then the new one
        same = (
            (succ[:, a, 3:] == codec.decoder(episodes)._frames(td["layout"], out["achieved_goal"].unsqueeze(1), None))
            .float()
            .mean()
        )
        assert same > 0.99, (a, same)
        assert torch.equal(succ[:, a, :3], batch["observation"][:, 3:])
