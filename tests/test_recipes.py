"""Smoke tests: the recipes run end to end with tiny Hydra overrides."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_simmetric import load_encoder
from torchrl_simmetric.config import list_override
from torchrl_simmetric.data import load_dataset

ROOT = Path(__file__).resolve().parents[1]


def run_recipe(name, *overrides, cwd=ROOT):
    cmd = [sys.executable, str(ROOT / "recipes" / name), *overrides]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.mark.slow
def test_collect_recipe_writes_a_loadable_dataset(tmp_path):
    out = tmp_path / "ds"
    proc = run_recipe(
        "collect.py",
        "env=nav2d",
        "num_transitions=4000",
        "epsilon=0.3",
        f"out_dir={out}",
        "env.grid_size=8",
        "env.num_obstacles=3",
        "env.min_goal_dist=4",
        "num_envs=32",
        "progress=false",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert str(out) in proc.stdout
    assert not list(tmp_path.glob("*.log")), "the recipe left a Hydra log file in the working directory"
    meta = json.loads((out / "meta.json").read_text())
    assert meta["env"]["kwargs"]["grid_size"] == 8 and meta["collection"]["epsilon"] == 0.3
    assert (out / "config.yaml").exists()
    rb = load_dataset(out, batch_size=16)
    assert len(rb) == 4000 and rb.sample()["observation"].shape == (16, 3, 8, 8)


@pytest.mark.slow
def test_collect_recipe_reports_bad_input_before_work(tmp_path):
    proc = run_recipe("collect.py", "env.layout=maze", f"out_dir={tmp_path / 'x'}", "progress=false")
    assert proc.returncode != 0
    assert "unknown Nav2D layout 'maze'" in proc.stderr
    assert not (tmp_path / "x").exists()


TINY_NAV2D = ["env.grid_size=8", "env.num_obstacles=3", "env.min_goal_dist=4", "env.max_steps=20", "progress=false"]
TINY_PRETRAIN = [
    "num_transitions=3000",
    "num_envs=32",
    "single_step.steps=5",
    "multi_step.steps=5",
    "batch_size=16",
    "encoder.latent_dim=16",
    "encoder.hidden_channels=[8,8,8,8,8]",
    "analysis.num_states=2",
    "analysis.tsne_states=40",
]


@pytest.mark.slow
def test_reproduce_runs_end_to_end_on_a_tiny_problem_with_a_pretraining_per_seed(tmp_path):
    """Every stage, with pretrain_per_seed=true: each DQN seed's pretrained inits load the
    encoders of a pretraining run with that seed (the shared pretraining runs in the other
    reproduce tests)."""
    out = tmp_path / "rep"
    dqn = ["total_steps=80", "warmup_steps=20", "eval.every=40", "eval.episodes=4"]
    proc = run_recipe(
        "reproduce.py",
        f"out_dir={out}",
        "seeds=[0,1]",
        "n_jobs=2",
        "pretrain_per_seed=true",
        *TINY_NAV2D,
        list_override("pretrain_overrides", TINY_PRETRAIN),
        list_override("dqn_overrides", dqn),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("figure2.png", "results.md", "results.json", "pretrain_0/multi_step_encoder.pt"):
        assert (out / name).exists(), name
    assert not (out / "pretrain").exists()
    runs = sorted(p.name for p in (out / "dqn").iterdir())
    assert runs == ["multi_step_0", "multi_step_1", "none_0", "none_1", "single_step_0", "single_step_1"]
    results = json.loads((out / "results.json").read_text())
    assert set(results) == {"multi_step", "single_step", "none"} and results["none"]["seeds"] == 2
    for seed in (0, 1):
        assert json.loads((out / f"pretrain_{seed}" / "summary.json").read_text())["config"]["seed"] == seed
        summary = json.loads((out / "dqn" / f"multi_step_{seed}" / "summary.json").read_text())
        assert Path(summary["encoder_path"]) == out / f"pretrain_{seed}"
    phi = [load_encoder(out / f"pretrain_{seed}", "multi_step") for seed in (0, 1)]
    weights = [torch.cat([p.detach().flatten() for p in encoder.parameters()]) for encoder in phi]
    assert weights[0].shape == weights[1].shape and not torch.equal(*weights)  # two pretrainings


@pytest.mark.slow
def test_reproduce_runs_on_the_point_mass_with_a_launcher_without_n_jobs(tmp_path):
    """The point mass end to end, through another Hydra launcher (a cluster's submitit_slurm has
    no n_jobs; here the basic one, which runs the sweep in one process) that gets the sweep
    without the joblib-only option."""
    out = tmp_path / "rep_pm"
    pretrain = [
        "num_transitions=1200",
        "num_envs=16",
        "frames_per_batch=256",
        "single_step.steps=4",
        "multi_step.steps=4",
        "batch_size=16",
        "encoder.latent_dim=16",
        "encoder.hidden_channels=[8,8,8,8,8,8]",
        "analysis.num_states=2",
    ]
    dqn = [
        "total_steps=48",
        "warmup_steps=24",
        "eval.every=24",
        "eval.episodes=2",
        "collector.num_envs=2",
        "collector.steps_per_batch=4",
    ]
    proc = run_recipe(
        "reproduce.py",
        "env=point_mass",
        f"out_dir={out}",
        "launcher=basic",
        "seeds=[0]",
        "env.grid_size=6",
        "env.num_obstacles=3",
        "env.min_goal_dist=3",
        "env.max_steps=30",
        "env.image_size=24",
        "env.view_size=4.0",
        "progress=false",
        list_override("pretrain_overrides", pretrain),
        list_override("dqn_overrides", dqn),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "hydra.launcher.n_jobs" not in proc.stdout
    for name in ("figure2.png", "results.md", "pretrain/figure5.png", "dqn/multi_step_0/summary.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "dqn" / "none_0" / "summary.json").read_text())
    assert summary["config"]["env"]["name"] == "point_mass"


@pytest.mark.slow
def test_collect_recipe_overwrite_of_the_working_directory_deletes_nothing(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    proc = run_recipe(
        "collect.py", "out_dir=.", "overwrite=true", "num_transitions=64", "num_envs=8", "progress=false", cwd=tmp_path
    )
    assert proc.returncode != 0
    assert "working directory or one of its ancestors" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.slow
def test_reproduce_runs_through_the_submitit_local_launcher(tmp_path):
    """The cluster path (launcher=submitit_slurm) with jobs as local processes: the same code,
    hydra-submitit-launcher's submitit_local. With inits=[none] alone no encoder is read, so
    the pretraining stage is skipped."""
    out = tmp_path / "rep_sub"
    dqn = ["total_steps=40", "warmup_steps=20", "eval.every=40", "eval.episodes=2"]
    proc = run_recipe(
        "reproduce.py",
        f"out_dir={out}",
        "launcher=submitit_local",
        "seeds=[0]",
        "inits=[none]",
        *TINY_NAV2D,
        list_override("pretrain_overrides", TINY_PRETRAIN),
        list_override("dqn_overrides", dqn),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "recipes/pretrain.py" not in proc.stdout + proc.stderr and not (out / "pretrain").exists()
    assert "Submitit 'local' sweep" in proc.stdout + proc.stderr
    assert sorted(p.name for p in (out / "dqn").iterdir()) == ["none_0"]
    assert json.loads((out / "dqn" / "none_0" / "summary.json").read_text())["env_steps"] >= 40
    assert set(json.loads((out / "results.json").read_text())) == {"none"}


@pytest.mark.slow
def test_reproduce_refuses_bad_inits_before_the_pretraining(tmp_path):
    out = tmp_path / "rep"
    proc = run_recipe("reproduce.py", f"out_dir={out}", "inits=[foo]", "progress=false")
    assert proc.returncode != 0 and "inits must be distinct names among" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "change, phrase",
    [
        (dict(inits=("none", "none")), "inits must be distinct names among"),
        (dict(inits=()), "inits must be distinct names among"),
        (dict(seeds=()), "seeds must be distinct non-negative integers"),
        (dict(seeds=(0, 0)), "seeds must be distinct non-negative integers"),
        (dict(n_jobs=0), "n_jobs must be >= 1"),
    ],
)
def test_reproduce_settings_are_checked_before_any_stage(tmp_path, change, phrase):
    from conftest import tiny_reproduce_settings

    from torchrl_simmetric.reproduce import run_reproduce

    with pytest.raises(ValueError, match=re.escape(phrase)):
        run_reproduce(tiny_reproduce_settings(tmp_path / "rep", **change))
    assert not (tmp_path / "rep").exists()


def test_reproduce_gives_each_job_its_share_of_threads_unless_the_caller_set_them(capfd, monkeypatch):
    """A job launched by reproduce sees OMP_NUM_THREADS = its share of the cores, or the caller's
    own value when the caller set one (other work may share the cores)."""
    from torchrl_simmetric.reproduce import _run

    show = [sys.executable, "-c", "import os; print('threads', os.environ['OMP_NUM_THREADS'])"]
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    _run(show, threads=3)
    assert "threads 3" in capfd.readouterr().out
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    _run(show, threads=3)
    assert "threads 1" in capfd.readouterr().out


def test_the_figure_title_says_what_sets_the_comparison_apart(tmp_path):
    from conftest import tiny_reproduce_settings

    from torchrl_simmetric.reproduce import figure_title

    plain = ("preset=cpu", "env.distractors=0", "env.distractor_noise=0.0")
    assert figure_title(tiny_reproduce_settings(tmp_path, preset="cpu", common=plain)) == "nav2d (cpu preset)"
    moving = ("preset=cpu", "env.distractors=2", "env.distractor_noise=0.05")
    settings = tiny_reproduce_settings(tmp_path, preset="cpu", common=moving, pretrain_per_seed=True)
    assert figure_title(settings) == "nav2d (cpu preset, 2 distractors, noise 0.05, a pretraining per seed)"
