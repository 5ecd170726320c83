"""The pretraining pipeline on a tiny problem: outputs, encoders, resume."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_simmetric import load_encoder
from torchrl_simmetric.data import collect_dataset
from torchrl_simmetric.pretrain import run_pretraining

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(grid_size=8, num_obstacles=4, min_goal_dist=4, max_steps=30)
TINY = [
    "env.grid_size=8", "env.num_obstacles=4", "env.min_goal_dist=4", "env.max_steps=30",
    "batch_size=16", "encoder.latent_dim=16", "encoder.hidden_channels=[8,8,8,8,8]",
    "analysis.num_states=2", "analysis.tsne_states=40", "log_every=5", "checkpoint_every=5",
    "progress=false",
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("pre") / "data"
    return collect_dataset(out, env_kwargs=ENV, num_transitions=4000, num_envs=64, frames_per_batch=1024, progress=False)


def config(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("pretrain", overrides=[*TINY, *overrides])


def test_recipe_writes_encoders_logs_figures_and_summary(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "pretrain.py"), f"out_dir={out}", "num_transitions=3000",
         "num_envs=32", "single_step.steps=10", "multi_step.steps=10", *TINY],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(out) in proc.stdout
    for name in ("config.yaml", "summary.json", "single_step_encoder.pt", "multi_step_encoder.pt",
                 "attention.png", "attention_by_distance.png", "corridor_tsne.png", "analysis.json",
                 "dataset/meta.json", "logs/pretrain/scalars/multi_step/loss_metric.csv"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["single_step"]["steps"] == 10 and summary["multi_step"]["steps"] == 10
    assert "attention_by_distance" in summary["analysis"] and "corridor" in summary["analysis"]
    for kind in ("single_step", "multi_step"):
        encoder = load_encoder(out, kind)
        assert encoder(torch.zeros(3, 3, 8, 8)).shape == (3, 16)
        assert encoder.env["kwargs"]["grid_size"] == 8


def test_resume_continues_with_identical_state(tmp_path, dataset):
    base = [f"dataset={dataset}", "single_step.steps=10", "analysis.enabled=false"]
    straight = run_pretraining(config(*base, "multi_step.steps=20", f"out_dir={tmp_path / 'a'}"))
    run_pretraining(config(*base, "multi_step.steps=10", f"out_dir={tmp_path / 'b'}"))
    resumed = run_pretraining(config(*base, "multi_step.steps=20", f"out_dir={tmp_path / 'b'}", "resume=true"))
    a = load_encoder(tmp_path / "a", "multi_step").state_dict()
    b = load_encoder(tmp_path / "b", "multi_step").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["multi_step"]["steps"] == straight["multi_step"]["steps"] == 20
    psi_a = load_encoder(tmp_path / "a", "single_step").state_dict()
    psi_b = load_encoder(tmp_path / "b", "single_step").state_dict()
    assert all(torch.equal(psi_a[k], psi_b[k]) for k in psi_a)


def test_bad_input_is_refused_before_training(tmp_path, dataset):
    run_pretraining(config(f"dataset={dataset}", "single_step.steps=2", "multi_step.steps=2",
                           "analysis.enabled=false", f"out_dir={tmp_path / 'r'}"))
    with pytest.raises(FileExistsError, match="resume=true"):
        run_pretraining(config(f"dataset={dataset}", f"out_dir={tmp_path / 'r'}"))
    from torchrl_simmetric.data import DatasetError

    with pytest.raises(DatasetError, match="no dataset at"):
        run_pretraining(config(f"dataset={tmp_path / 'missing'}", f"out_dir={tmp_path / 's'}"))
    with pytest.raises(FileNotFoundError, match="finished `python recipes/pretrain.py` run"):
        load_encoder(tmp_path / "nothing", "multi_step")
    with pytest.raises(ValueError, match="kind must be one of"):
        load_encoder(tmp_path / "r", "both")
