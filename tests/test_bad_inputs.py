"""The bad-input matrix: each case is an input and the phrase its error must contain; every one
is refused before any work (no training step, no folder left behind). Table-driven and fast:
settings, components and configs in-process; the recipes' own command lines in
test_recipes.py / test_data.py."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage

from torchrl_simmetric.config import (
    dqn_settings_from_config,
    pretrain_settings_from_config,
    reproduce_settings_from_config,
)
from torchrl_simmetric.data import CollectionSettings, DatasetError, collect_dataset, load_dataset
from torchrl_simmetric.data.her import GoalReplayBuffer
from torchrl_simmetric.dqn import DQNSettings
from torchrl_simmetric.dqn.exploration import make_egreedy
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.folders import FolderError, check_replaceable, open_run_folder
from torchrl_simmetric.modules import CoordConvEncoder, ForwardModel, InverseDynamicsHead
from torchrl_simmetric.objectives import InverseDynamicsLoss, RecursiveMetricLoss
from torchrl_simmetric.pretrain import MultiStepSettings, PretrainSettings, SingleStepSettings
from torchrl_simmetric.pretrain.settings import DataSettings
from torchrl_simmetric.pretrain.stages import check_multi_step

ROOT = Path(__file__).resolve().parents[1]
ENC = {"latent_dim": 8, "hidden_channels": [4] * 5, "kernel_sizes": [1, 1, 1, 3, 3, 3], "pool_after": [1] * 6}

# ---- DQN settings: (keyword arguments, phrase) ---------------------------------------------
DQN_CASES = [
    (dict(total_steps=0), "total_steps must be an integer >= 1"),
    (dict(total_steps=-10), "total_steps must be an integer >= 1"),
    (dict(total_steps=2.5), "total_steps must be an integer >= 1"),
    (dict(num_envs=0), "collector.num_envs must be an integer >= 1"),
    (dict(steps_per_batch=0), "collector.steps_per_batch must be an integer >= 1"),
    (dict(batch_size=0), "batch_size must be an integer >= 1"),
    (dict(capacity=16, batch_size=32), "buffer.capacity (16) must hold at least one batch"),
    (dict(capacity=0), "buffer.capacity must be an integer >= 1"),
    (dict(warmup_steps=-1), "warmup_steps must be an integer >= 0"),
    (dict(warmup_steps=5000, capacity=1000), "warmup_steps (5000) exceeds buffer.capacity"),
    (dict(eval_every=-5), "eval.every must be an integer >= 0"),
    (dict(eval_episodes=0), "eval.episodes must be an integer >= 1"),
    (dict(seed=-1), "seed must be an integer >= 0"),
    (dict(seed=True), "seed must be an integer >= 0"),
    (dict(gamma=1.5), "gamma must lie in (0, 1]"),
    (dict(gamma=0.0), "gamma must lie in (0, 1]"),
    (dict(gamma=-0.3), "gamma must lie in (0, 1]"),
    (dict(tau=0.0), "tau must lie in (0, 1]"),
    (dict(tau=2.0), "tau must lie in (0, 1]"),
    (dict(lr=0.0), "lr must be > 0"),
    (dict(lr=-1e-3), "lr must be > 0"),
    (dict(updates_per_step=0.0), "updates_per_step must be > 0"),
    (dict(env_kwargs={"grid_size": 8, "layout": "corridor"}), "env.layout=corridor is the fixed corridor"),
]


@pytest.mark.parametrize("kwargs, phrase", DQN_CASES)
def test_dqn_settings(kwargs, phrase):
    base = {"env_kwargs": {"grid_size": 8, "num_obstacles": 0}, "total_steps": 100}
    with pytest.raises(ValueError, match=_re(phrase)):
        DQNSettings(**{**base, **kwargs})


# ---- exploration, HER buffer ---------------------------------------------------------------
EXPLORATION_CASES = [
    (dict(eps_init=3.0), "eps_init must lie in [0, 1]"),
    (dict(eps_init=-0.1, eps_end=-0.2), "eps_init must lie in [0, 1]"),
    (dict(eps_end=1.5), "eps_end must lie in [0, 1]"),
    (dict(eps_init=0.1, eps_end=0.5), "must not exceed eps_init"),
    (dict(eps_steps=0), "eps_steps must be a positive integer"),
    (dict(eps_steps=-100), "eps_steps must be a positive integer"),
    (dict(schedule="step"), "schedule must be one of linear, exponential"),
]


@pytest.mark.parametrize("kwargs, phrase", EXPLORATION_CASES)
def test_exploration(kwargs, phrase):
    from torchrl.data import Categorical

    args = {"eps_init": 0.9, "eps_end": 0.2, "eps_steps": 100, **kwargs}
    with pytest.raises(ValueError, match=_re(phrase)):
        make_egreedy(Categorical(4), **args)


BUFFER_CASES = [
    (dict(strategy="later"), "unknown HER strategy 'later'"),
    (dict(mode="copy"), "unknown HER mode 'copy'"),
    (dict(her_ratio=1.2), "her_ratio must lie in [0, 1]"),
    (dict(her_ratio=-0.1), "her_ratio must lie in [0, 1]"),
    (dict(env_name="cartpole"), "supports env_name nav2d or point_mass"),
]


@pytest.mark.parametrize("kwargs, phrase", BUFFER_CASES)
def test_her_buffer(kwargs, phrase):
    with pytest.raises(ValueError, match=_re(phrase)):
        GoalReplayBuffer(LazyTensorStorage(10), **{"grid_size": 8, **kwargs})


# ---- pretraining settings ------------------------------------------------------------------
def _pretrain(**kwargs):
    return PretrainSettings(data=DataSettings(env_kwargs={"grid_size": 8}), encoder=ENC, **kwargs)


PRETRAIN_CASES = [
    (lambda: _pretrain(batch_size=1), "batch_size must be an integer >= 2"),
    (lambda: _pretrain(batch_size=0), "batch_size must be an integer >= 2"),
    (lambda: _pretrain(log_every=-1), "log_every must be an integer >= 0"),
    (lambda: _pretrain(checkpoint_every=-2), "checkpoint_every must be an integer >= 0"),
    (lambda: _pretrain(seed=-3), "seed must be an integer >= 0"),
    (
        lambda: _pretrain(side_by_side=True, multi_step=MultiStepSettings(init="psi")),
        "multi_step.init=psi would copy an untrained psi",
    ),
    (lambda: SingleStepSettings(steps=0), "single_step.steps must be >= 1"),
    (lambda: SingleStepSettings(lr=0.0), "single_step.steps must be >= 1 and single_step.lr > 0"),
    (lambda: SingleStepSettings(head_inputs="sum"), "single_step.head_inputs must be one of"),
    (lambda: SingleStepSettings(stop_accuracy=97), "single_step.stop_accuracy must lie in (0, 1]"),
    (lambda: SingleStepSettings(stop_accuracy=0), "single_step.stop_accuracy must lie in (0, 1]"),
    (lambda: MultiStepSettings(steps=0), "multi_step.steps must be >= 1"),
    (lambda: MultiStepSettings(lr=-1.0), "multi_step.lr > 0"),
    (lambda: MultiStepSettings(init="zeros"), "multi_step.init must be one of"),
    (lambda: check_multi_step(MultiStepSettings(gamma=1.0)), "multi_step.gamma must lie in (0, 1)"),
    (lambda: check_multi_step(MultiStepSettings(gamma=0.0)), "multi_step.gamma must lie in (0, 1)"),
    (lambda: check_multi_step(MultiStepSettings(tau=0.0)), "multi_step."),
    (lambda: check_multi_step(MultiStepSettings(targets="oracle")), "multi_step.targets must be one of"),
    (lambda: check_multi_step(MultiStepSettings(action_reduction="median")), "multi_step.action_reduction"),
    (lambda: check_multi_step(MultiStepSettings(pairs="some")), "multi_step.pairs"),
    (lambda: check_multi_step(MultiStepSettings(distance_loss="l3")), "multi_step.distance_loss"),
    (lambda: check_multi_step(MultiStepSettings(base_scale="max")), "multi_step.base_scale"),
    (lambda: check_multi_step(MultiStepSettings(relative_floor=0.0)), "relative_floor must be > 0"),
    (lambda: check_multi_step(MultiStepSettings(partner_rows=0)), "partner_rows must be a positive int"),
    (lambda: check_multi_step(MultiStepSettings(reset_model_every=-5)), "reset_model_every must be >= 1"),
]


@pytest.mark.parametrize("make, phrase", PRETRAIN_CASES)
def test_pretrain_settings(make, phrase):
    with pytest.raises(ValueError, match=_re(phrase)):
        make()


# ---- the env -------------------------------------------------------------------------------
ENV_CASES = [
    (dict(grid_size=1), "grid_size must be an integer >= 2"),
    (dict(grid_size=0), "grid_size must be an integer >= 2"),
    (dict(grid_size=10.5), "grid_size must be an integer"),
    (dict(num_obstacles=-1), "num_obstacles must be an integer >= 0"),
    (dict(obstacle_diameter=0), "obstacle_diameter must be an integer >= 1"),
    (dict(min_goal_dist=0), "min_goal_dist must be an integer >= 1"),
    (dict(max_steps=0), "max_steps must be an integer >= 1"),
    (dict(grid_size=4, num_obstacles=20), "can cover"),
    (dict(layout="maze"), "unknown Nav2D layout 'maze'"),
]


@pytest.mark.parametrize("kwargs, phrase", ENV_CASES)
def test_env(kwargs, phrase):
    with pytest.raises(ValueError, match=_re(phrase)):
        Nav2DEnv(**{"grid_size": 8, "num_obstacles": 2, "min_goal_dist": 4, **kwargs})


def test_env_step_with_out_of_range_actions():
    env = Nav2DEnv(grid_size=8, num_obstacles=2, min_goal_dist=4, batch_size=(2,), seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match=_re("actions must lie in [0, 4)")):
        env.step(td.set("action", torch.tensor([0, 7])))


# ---- collection and datasets ---------------------------------------------------------------
COLLECT_CASES = [
    (dict(num_transitions=0), "num_transitions must be a positive integer"),
    (dict(num_transitions=-5), "num_transitions must be a positive integer"),
    (dict(num_transitions=True), "num_transitions must be a positive integer"),
    (dict(num_envs=0), "num_envs and frames_per_batch must be positive"),
    (dict(frames_per_batch=0), "num_envs and frames_per_batch must be positive"),
    (dict(epsilon=1.5), "epsilon must lie in"),
    (dict(epsilon=-0.5), "epsilon must lie in"),
    (dict(env_name="cartpole"), "no dataset codec for env 'cartpole'"),
]


@pytest.mark.parametrize("kwargs, phrase", COLLECT_CASES)
def test_collection(tmp_path, kwargs, phrase):
    settings = CollectionSettings(
        **{"env_kwargs": {"grid_size": 8, "num_obstacles": 2, "min_goal_dist": 4}, "num_transitions": 64, **kwargs}
    )
    with pytest.raises(ValueError, match=_re(phrase)):
        collect_dataset(tmp_path / "ds", settings, progress=False)
    assert list(tmp_path.iterdir()) == []


DATASET_CASES = [
    ("missing", "no dataset at"),
    ("file", "is a file, not a dataset folder"),
    ("foreign", "not a torchrl-simmetric dataset"),
    ("bad_json", "is not valid JSON"),
    ("other_format", "lacks format"),
    ("old_version", "uses dataset format version 0"),
]


@pytest.mark.parametrize("case, phrase", DATASET_CASES)
def test_load_dataset(tmp_path, case, phrase):
    path = tmp_path / "ds"
    if case == "file":
        path.write_text("x")
    elif case != "missing":
        path.mkdir()
        (path / "notes.txt").write_text("mine")
        meta = {
            "bad_json": "{",
            "other_format": '{"format": "x"}',
            "old_version": '{"format": "torchrl_simmetric.dataset", "version": 0}',
        }.get(case)
        if meta is not None:
            (path / "meta.json").write_text(meta)
    with pytest.raises(DatasetError, match=_re(phrase)):
        load_dataset(path)


# ---- output folders ------------------------------------------------------------------------
def test_overwrite_refusals(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "a.txt").write_text("x")
    (tmp_path / "file").write_text("x")
    open_run_folder(tmp_path / "run", "pretrain", {"batch_size": 4}, resume=False)
    cases = [
        (".", "working directory or one of its ancestors"),
        ("..", "working directory or one of its ancestors"),
        (str(tmp_path), "working directory or one of its ancestors"),
        ("mine", "did not write (a.txt)"),
        ("file", "is a file"),
        ("run", "holds a torchrl-simmetric pretrain, not a dataset"),
    ]
    for out, phrase in cases:
        with pytest.raises(FolderError, match=_re(phrase)):
            check_replaceable(out, "dataset")


RESUME_CASES = [
    (("dqn_her", {"batch_size": 4}, True), "holds a pretrain run, not a dqn_her run"),
    (("pretrain", {"batch_size": 8}, True), "batch_size: 4 there, 8 now"),
    (("pretrain", {"batch_size": 2, "gamma": 0.5}, True), "batch_size: 4 there, 2 now"),
    (("pretrain", {"batch_size": 4}, False), "already holds a run: pass resume=true"),
]


@pytest.mark.parametrize("args, phrase", RESUME_CASES)
def test_resume_refusals(tmp_path, args, phrase):
    run = open_run_folder(tmp_path / "run", "pretrain", {"batch_size": 4}, resume=False)
    (run / "x.pt").write_text("x")
    kind, config, resume = args
    with pytest.raises(FolderError, match=_re(phrase)):
        open_run_folder(run, kind, config, resume=resume)


# ---- the losses ----------------------------------------------------------------------------
def _batch(n, action=None):
    action = torch.randint(4, (n,)) if action is None else action
    return TensorDict(
        {"observation": torch.randn(n, 3, 8, 8), "action": action, ("next", "observation"): torch.randn(n, 3, 8, 8)},
        [n],
    )


def _encoder():
    return CoordConvEncoder(
        (3, 8, 8), latent_dim=8, hidden_channels=(4, 4), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )


def _id_loss():
    enc = _encoder()
    return InverseDynamicsLoss(enc, InverseDynamicsHead(enc.latent_dim, 4))


def _metric_loss(**kwargs):
    phi = _encoder()
    return RecursiveMetricLoss(phi, ForwardModel(phi.latent_dim, 4), base_encoder=_encoder(), num_actions=4, **kwargs)


LOSS_CASES = [
    (lambda: _id_loss()(_batch(0)), "empty batch"),
    (lambda: _id_loss()(_batch(4, torch.tensor([0, 1, 2, 9]))), "indices must lie in [0, 3]"),
    (lambda: _id_loss()(_batch(4, torch.tensor([0, -1, 2, 3]))), "indices must lie in [0, 3]"),
    (lambda: _id_loss()(_batch(4, torch.rand(4))), "Float actions are not cast"),
    (lambda: _id_loss()(_batch(4, torch.rand(4, 4))), "rows are not one-hot"),
    (lambda: _id_loss()(_batch(4).exclude("action")), "action"),
    (lambda: _metric_loss()(_batch(1)), "needs at least 2 states per batch"),
    (lambda: _metric_loss()(_batch(0)), "needs at least 2 states per batch"),
    (lambda: _metric_loss()(_batch(4, torch.tensor([0, 1, 2, 4]))), "indices must lie in [0, 3]"),
    (lambda: _metric_loss(gamma=1.2), "gamma must lie in (0, 1)"),
    (lambda: _metric_loss(action_reduction="median"), "action_reduction"),
    (lambda: _metric_loss(distance_loss="huber2"), "distance_loss"),
]


@pytest.mark.parametrize("call, phrase", LOSS_CASES)
def test_losses(call, phrase):
    with pytest.raises((ValueError, KeyError), match=_re(phrase)):
        call()


# ---- configs from the command line: a type error names the key ------------------------------
CONFIG_CASES = [
    ("dqn_her", "total_steps=abc", "total_steps must be an integer, got 'abc'"),
    ("dqn_her", "total_steps=2.5", "total_steps must be an integer, got 2.5"),
    ("dqn_her", "batch_size=true", "batch_size must be an integer, got True"),
    ("dqn_her", "gamma=high", "gamma must be a number, got 'high'"),
    ("dqn_her", "exploration.eps_init=lots", "exploration.eps_init must be a number"),
    ("dqn_her", "buffer.capacity=big", "buffer.capacity must be an integer"),
    ("dqn_her", "gamma=1.5", "gamma must lie in (0, 1]"),
    ("dqn_her", "total_steps=-10", "total_steps must be an integer >= 1"),
    ("dqn_her", "buffer.capacity=8", "buffer.capacity (8) must hold at least one batch"),
    ("dqn_her", "eval.every=-1", "eval.every must be an integer >= 0"),
    ("pretrain", "batch_size=1", "batch_size must be an integer >= 2"),
    ("pretrain", "multi_step.lr=fast", "multi_step.lr must be a number, got 'fast'"),
    ("pretrain", "single_step.steps=many", "single_step.steps must be an integer, got 'many'"),
    ("pretrain", "log_every=-1", "log_every must be an integer >= 0"),
    ("pretrain", "seed=-1", "seed must be an integer >= 0"),
    ("reproduce", "pretrain_per_seed=maybe", "pretrain_per_seed must be true or false, got 'maybe'"),
    ("reproduce", "n_jobs=two", "n_jobs must be an integer, got 'two'"),
]


@pytest.mark.parametrize("recipe, override, phrase", CONFIG_CASES)
def test_config_values(recipe, override, phrase):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(recipe, overrides=[override])
    read = {
        "dqn_her": dqn_settings_from_config,
        "pretrain": pretrain_settings_from_config,
        "reproduce": lambda cfg: reproduce_settings_from_config(cfg, "default"),
    }[recipe]
    with pytest.raises(ValueError, match=_re(phrase)):
        read(cfg)


def _re(phrase: str) -> str:
    import re

    return re.escape(phrase)


def test_the_matrix_has_at_least_a_hundred_cases():
    cases = (
        len(DQN_CASES)
        + len(EXPLORATION_CASES)
        + len(BUFFER_CASES)
        + len(PRETRAIN_CASES)
        + len(ENV_CASES)
        + 1
        + len(COLLECT_CASES)
        + len(DATASET_CASES)
        + 6
        + len(RESUME_CASES)
        + len(LOSS_CASES)
        + len(CONFIG_CASES)
    )
    assert cases >= 100, cases
    stated = (ROOT / "docs" / "index.md").read_text()
    assert f"{cases} bad inputs tried" in stated, f"docs/index.md should say: {cases} bad inputs tried"
