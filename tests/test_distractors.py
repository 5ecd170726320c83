"""Nav2D with distractors: moving objects the agent cannot affect, in a fourth channel."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_simmetric.envs import Nav2DEnv

SMALL = dict(grid_size=8, num_obstacles=3, obstacle_diameter=2, min_goal_dist=4, max_steps=12)


def rollout(env, steps, seed=5):
    """Expert and random actions mixed (drawn here, not by the env), with automatic resets."""
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    frames = []
    for _ in range(steps):
        expert = env.expert_action(td)
        random = torch.randint(4, expert.shape, generator=gen)
        td.set("action", torch.where(torch.rand(expert.shape, generator=gen) < 0.3, random, expert))
        step, td = env.step_and_maybe_reset(td)
        frames.append((step.clone(), env.distractor_cells if env.distractors else None))
    return frames


def test_distractors_change_nothing_but_their_channel():
    plain = Nav2DEnv(**SMALL, batch_size=(6,), seed=3)
    busy = Nav2DEnv(**SMALL, distractors=3, distractor_noise=0.1, batch_size=(6,), seed=3)
    assert busy.observation_spec["observation"].shape == (6, 4, 8, 8)
    episodes = 0
    for (a, _), (b, _) in zip(rollout(plain, 60), rollout(busy, 60), strict=True):
        assert torch.equal(a["observation"], b["observation"][:, :3])
        assert torch.equal(a["next", "observation"], b["next", "observation"][:, :3])
        assert torch.equal(a["action"], b["action"])  # the expert chose the same moves
        for key in ("achieved_goal", "desired_goal"):
            assert torch.equal(a[key], b[key]) and torch.equal(a["next", key], b["next", key])
        for key in ("reward", "done", "terminated", "truncated"):
            assert torch.equal(a["next", key], b["next", key])
        episodes += int(a["next", "done"].sum())
    assert episodes >= 6  # resets happened along the way


def test_distractors_random_walk_bounces_and_is_drawn():
    env = Nav2DEnv(**{**SMALL, "max_steps": 100}, distractors=4, batch_size=(16,), seed=0)
    td = env.reset()
    before = env.distractor_cells
    seen = torch.zeros(4, dtype=torch.long)
    gen = torch.Generator().manual_seed(2)
    for _ in range(80):  # env.step without resets: the walk alone moves them
        td.set("action", torch.randint(4, (16,), generator=gen))
        td = env.step(td)["next"]
        after = env.distractor_cells
        moved = after - before
        assert bool(((after >= 0) & (after < 8)).all()), "a distractor left the grid"
        assert bool((moved.abs().sum(-1) == 1).all()), "each distractor moves exactly one cell per step"
        for i, d in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
            seen[i] += int((moved == torch.tensor(d)).all(-1).sum())
        # channel 3 is +1 exactly on the distractors' cells (no noise here)
        drawn = torch.full((16, 8, 8), -1.0)
        drawn[torch.arange(16).repeat_interleave(4), after[..., 0].reshape(-1), after[..., 1].reshape(-1)] = 1.0
        assert torch.equal(td["observation"][:, 3], drawn)
        before = after
    share = seen / seen.sum()
    assert bool(((share > 0.2) & (share < 0.3)).all()), f"directions not uniform: {share.tolist()}"
    # a distractor in a corner that moves off the grid comes back in
    cells = torch.tensor([[[0, 0]]]).expand(1, 400, 2).contiguous()
    walked = env._walked(cells, torch.Generator().manual_seed(0))
    assert set(map(tuple, walked[0].tolist())) == {(1, 0), (0, 1)}


def test_distractor_noise_has_the_asked_density():
    env = Nav2DEnv(**SMALL, distractor_noise=0.2, batch_size=(32,), seed=1)
    on = [float((step["next", "observation"][:, 3] > 0).float().mean()) for step, _ in rollout(env, 40)]
    assert abs(sum(on) / len(on) - 0.2) < 0.01  # 32 x 64 cells x 40 steps: s.e. ~0.0016


def test_redraw_distractors_changes_only_their_channel():
    env = Nav2DEnv(**SMALL, distractors=2, batch_size=(5,), seed=0)
    obs = env.reset()["observation"]
    new = env.redraw_distractors(obs, torch.Generator().manual_seed(1))
    assert torch.equal(new[:, :3], obs[:, :3]) and not torch.equal(new[:, 3], obs[:, 3])
    shown = (new[:, 3] > 0).flatten(1).sum(-1)
    assert bool(((shown >= 1) & (shown <= 2)).all())  # two distractors, possibly on one cell
    with pytest.raises(ValueError, match="needs an env with distractors"):
        Nav2DEnv(**SMALL).redraw_distractors(obs)


@pytest.mark.parametrize(
    "kwargs, phrase",
    [
        ({"distractors": -1}, "distractors must be an integer >= 0"),
        ({"distractors": 1.5}, "distractors must be an integer >= 0"),
        ({"distractor_noise": 1.0}, r"distractor_noise must be a probability in \[0, 1\)"),
        ({"distractor_noise": -0.1}, r"distractor_noise must be a probability"),
    ],
)
def test_bad_distractor_settings_are_refused(kwargs, phrase):
    with pytest.raises(ValueError, match=phrase):
        Nav2DEnv(**SMALL, **kwargs)


def test_distractor_env_specs_and_constructor_kwargs():
    env = Nav2DEnv(**SMALL, distractors=2, distractor_noise=0.05, batch_size=(3,), seed=0)
    check_env_specs(env)
    kwargs = env.constructor_kwargs
    assert kwargs["distractors"] == 2 and kwargs["distractor_noise"] == 0.05
    assert "distractors" not in Nav2DEnv(**SMALL).constructor_kwargs  # the plain env's record is unchanged
    assert Nav2DEnv(**kwargs).observation_spec["observation"].shape[-3] == 4


def test_the_gymnasium_env_takes_distractors():
    import gymnasium

    import torchrl_simmetric  # noqa: F401 (registers the id)

    env = gymnasium.make("torchrl_simmetric/Nav2D-v0", render_mode="rgb_array", **SMALL, distractors=2)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (4, 8, 8) and env.observation_space["observation"].shape == (4, 8, 8)
    obs, *_ = env.step(0)
    assert env.observation_space.contains(obs)
    assert env.render().shape == (8, 8, 3)


@pytest.mark.slow
def test_distractors_flow_through_a_dataset(tmp_path):
    from torchrl_simmetric.data import CollectionSettings, collect_dataset, load_dataset, load_dataset_meta

    env_kwargs = {**SMALL, "distractors": 3}
    out = collect_dataset(
        tmp_path / "ds",
        CollectionSettings(env_kwargs=env_kwargs, num_transitions=512, num_envs=16, frames_per_batch=256),
        progress=False,
    )
    meta = load_dataset_meta(out)
    assert meta["env"]["kwargs"]["distractors"] == 3
    plain = collect_dataset(
        tmp_path / "plain",
        CollectionSettings(env_kwargs=SMALL, num_transitions=512, num_envs=16, frames_per_batch=256),
        progress=False,
    )
    per_transition = meta["bytes_on_disk"] / 512 - load_dataset_meta(plain)["bytes_on_disk"] / 512
    assert 0 < per_transition <= 2 * 3 * 2 + 1  # two cells of int8 per distractor, now and next
    rb = load_dataset(out, batch_size=64, successors=True, walk_steps=3, partners=("move",), check="full")
    batch = rb.sample()
    assert batch["observation"].shape == (64, 4, 8, 8)
    raw = rb.storage[batch["index"]]
    for key, cells in (("observation", raw["distractors"]), (("next", "observation"), raw["next", "distractors"])):
        drawn = torch.full((64, 8, 8), -1.0)
        cells = cells.long()
        drawn[torch.arange(64).repeat_interleave(3), cells[..., 0].reshape(-1), cells[..., 1].reshape(-1)] = 1.0
        assert torch.equal(batch[key][:, 3], drawn), key
    # every successor shows the next distractors (they move whatever the action)
    for a in range(4):
        assert torch.equal(batch["successors", "observation"][:, a, 3], batch["next", "observation"][:, 3])
    assert torch.equal(batch["partners", "move", "observation"][:, 3], batch["observation"][:, 3])
    # along the walk each distractor moves one cell a step, the same move for every sample of a group
    walk = batch["walk", "observation"][:, :, 3]
    assert walk.shape == (64, 3, 8, 8) and bool(((walk > 0).flatten(2).sum(-1) >= 1).all())
    # channels 0-2 are those of a plain render: the agent's world is untouched
    assert bool(((batch["observation"][:, 1] > 0).flatten(1).sum(-1) == 1).all())


class _Channels(torch.nn.Module):
    """A fixed random linear encoder of the chosen channels only."""

    def __init__(self, channels, size=8, seed=0):
        super().__init__()
        self.channels = list(channels)
        self.linear = torch.nn.Linear(len(self.channels) * size * size, 16)
        torch.nn.init.normal_(self.linear.weight, generator=torch.Generator().manual_seed(seed))
        self.observation_shape = (4, size, size)

    def forward(self, obs):
        return self.linear(obs[:, self.channels].flatten(1))


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_invariance_score_is_zero_for_an_encoder_blind_to_the_distractors(noise):
    from torchrl_simmetric.analysis import invariance_score, invariance_states, metric_invariance

    states = invariance_states({**SMALL, "distractors": 2, "distractor_noise": noise}, num_states=64, seed=0)
    blind, seeing, only = _Channels([0, 1, 2]), _Channels([0, 1, 2, 3]), _Channels([3])
    assert invariance_score(blind, states)["score"] == 0.0
    assert invariance_score(seeing, states)["score"] > 0.1
    assert invariance_score(only, states)["move_change"] == 0.0  # the agent's move is invisible to it (same noise)
    # the metric on psi: exactly 0 for a blind psi (every coupled pair differs in distractors only)
    assert metric_invariance(blind, states, walks=2)["score"] == 0.0
    seen = metric_invariance(seeing, states, walks=2)
    assert seen["score"] > 0 and seen["horizon"] == 25  # gamma 0.75: 0.75^25 < 1e-3


def test_the_invariance_ratio_works_on_any_env_through_its_redraw_hook():
    from torchrl_simmetric.analysis import invariance_ratio

    env = Nav2DEnv(**SMALL, distractors=3, batch_size=(32,), seed=4)
    td = env.reset()
    obs = td["observation"]
    td["action"] = env.expert_action(td)
    moved = env.step(td)["next", "observation"].clone()
    moved[:, 3] = obs[:, 3]  # the agent's step alone (the distractors walked too)
    redrawn = env.redraw_distractors(obs, torch.Generator().manual_seed(0))
    blind, reader = _Channels([0, 1, 2]), _Channels([3])
    assert invariance_ratio(blind, obs, redrawn, moved)["distractor_change"] == 0.0
    assert invariance_ratio(reader, obs, redrawn, moved)["distractor_change"] > 0.0
    with pytest.raises(ValueError, match="must have one shape"):
        invariance_ratio(blind, obs, redrawn[:3], moved)


def test_the_invariance_score_needs_distractors():
    from torchrl_simmetric.analysis import invariance_states

    with pytest.raises(ValueError, match="needs an env with distractors"):
        invariance_states(SMALL)


@pytest.mark.slow
def test_pretraining_on_distractors_reports_the_invariance_of_every_encoder(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "run"
    overrides = [f"env.{k}={v}" for k, v in SMALL.items()] + [
        "env.distractors=2",
        f"out_dir={out}",
        "num_transitions=3000",
        "num_envs=32",
        "single_step.steps=20",
        "multi_step.steps=10",
        "autoencoder.steps=10",
        "batch_size=16",
        "encoder.latent_dim=16",
        "encoder.hidden_channels=[8,8,8,8,8]",
        "analysis.num_states=2",
        "analysis.tsne_states=40",
        "analysis.exact_states=0",
        "analysis.yardstick_every=0",
        "analysis.invariance_states=16",
        "analysis.invariance_walks=1",
        "progress=false",
    ]
    proc = subprocess.run(
        [sys.executable, str(root / "recipes" / "pretrain.py"), *overrides], capture_output=True, text=True, cwd=root
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    invariance = json.loads((out / "summary.json").read_text())["analysis"]["invariance"]
    for kind in ("single_step", "multi_step", "autoencoder", "metric_on_psi"):
        assert invariance[kind]["score"] >= 0, kind
    assert len(invariance["distractor_attention_by_distance"]["multi_step"]) == 9
    assert (out / "distractor_attention.png").exists()
    from torchrl_simmetric.modules.io import load_encoder

    assert load_encoder(out, "autoencoder").observation_shape == (4, 8, 8)
    dqn = tmp_path / "dqn"
    proc = subprocess.run(
        [
            sys.executable,
            str(root / "recipes" / "dqn_her.py"),
            *[f"env.{k}={v}" for k, v in SMALL.items()],
            "env.distractors=2",
            "init=autoencoder",
            f"encoder_path={out}",
            f"out_dir={dqn}",
            "total_steps=40",
            "warmup_steps=16",
            "eval.every=40",
            "eval.episodes=2",
            "progress=false",
        ],
        capture_output=True,
        text=True,
        cwd=root,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((dqn / "summary.json").read_text())["init"] == "autoencoder"


def test_the_reconstruction_loss_trains_an_autoencoder_below_the_mean_image():
    from tensordict import TensorDict

    from torchrl_simmetric.modules import PixelDecoder
    from torchrl_simmetric.modules.io import build_encoder
    from torchrl_simmetric.objectives import ReconstructionLoss

    torch.manual_seed(0)
    env = Nav2DEnv(**SMALL, distractors=2, batch_size=(64,), seed=0)
    obs = env.reset()["observation"]
    batch = TensorDict({"observation": obs}, [64])
    arch = {"latent_dim": 16, "hidden_channels": [8] * 5, "kernel_sizes": [1, 1, 1, 3, 3, 3], "pool_after": [1] * 6}
    encoder = build_encoder((4, 8, 8), arch)
    loss = ReconstructionLoss(encoder, PixelDecoder(16, (4, 8, 8)))
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
    first = float(loss(batch)["loss_reconstruction"].detach())
    for _ in range(300):
        value = loss(batch)["loss_reconstruction"]
        optimizer.zero_grad()
        value.backward()
        optimizer.step()
    trained = float(loss(batch)["loss_reconstruction"].detach())
    mean_image = float((obs - obs.mean(0, keepdim=True)).pow(2).mean())  # the best fixed output
    assert trained < 0.5 * mean_image < first, (first, mean_image, trained)
    # any batch dims; a decoder of the wrong shape is refused with the fix
    assert loss(batch.reshape(8, 8))["loss_reconstruction"].shape == ()
    with pytest.raises(ValueError, match=r"PixelDecoder\(latent_dim, shape\)"):
        ReconstructionLoss(encoder, PixelDecoder(16, (3, 8, 8)))(batch)


def test_reproduce_refuses_an_autoencoder_init_without_one(tmp_path):
    from conftest import tiny_reproduce_settings

    from torchrl_simmetric.reproduce import check_reproduce

    with pytest.raises(ValueError, match=r"add autoencoder.steps=N to\s+pretrain_overrides"):
        check_reproduce(tiny_reproduce_settings(tmp_path, inits=("autoencoder", "none")))
    for steps in ("0", ""):
        with pytest.raises(ValueError, match="needs the pretraining to train one"):
            check_reproduce(
                tiny_reproduce_settings(
                    tmp_path, inits=("autoencoder",), pretrain_overrides=(f"autoencoder.steps={steps}",)
                )
            )
    trained = ("autoencoder.steps=5",)
    check_reproduce(tiny_reproduce_settings(tmp_path, inits=("autoencoder",), pretrain_overrides=trained))
