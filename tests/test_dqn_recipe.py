"""recipes/dqn_her.py: the contract's summary, encoder initialisation, and bad input."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_simmetric.checkpoint import load_checkpoint
from torchrl_simmetric.config import run_dqn_her_from_config
from torchrl_simmetric.modules import CoordConvEncoder
from torchrl_simmetric.pretrain import save_encoder

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "env.grid_size=8",
    "env.num_obstacles=0",
    "env.min_goal_dist=4",
    "env.max_steps=20",
    "encoder.latent_dim=16",
    "encoder.hidden_channels=[8,8,8,8,8]",
    "total_steps=120",
    "warmup_steps=40",
    "eval.every=60",
    "eval.episodes=4",
    "progress=false",
]


def config(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("dqn_her", overrides=[*TINY, *overrides])


def fake_pretrain_run(folder, grid_size):
    """A run folder holding encoders as recipes/pretrain.py saves them (untrained weights)."""
    env = {"name": "nav2d", "kwargs": {"grid_size": grid_size}}
    for kind in ("single_step", "multi_step"):
        enc = CoordConvEncoder((3, grid_size, grid_size), latent_dim=16, hidden_channels=(8, 8, 8, 8, 8))
        save_encoder(enc, folder / f"{kind}_encoder.pt", kind=kind, env=env)
    return folder


@pytest.mark.slow
def test_recipe_writes_the_contract_summary(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "dqn_her.py"), "init=none", "seed=1", f"out_dir={out}", *TINY],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(out) in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    for key in ("env_steps", "final_success_rate", "eval_success_rate", "wall_s"):
        assert key in summary
    assert summary["env_steps"] >= 120 and summary["seed"] == 1
    assert summary["autocast"]["requested"] == "auto" and summary["autocast"]["used"] in ("bf16", "none")
    assert f"autocast=auto -> {summary['autocast']['used']} ({summary['autocast']['reason']})" in proc.stdout
    assert (out / "logs" / "dqn_her" / "scalars" / "eval_success_rate.csv").exists()


@pytest.mark.slow
def test_init_from_a_pretraining_run_and_frozen_encoder(tmp_path):
    run = fake_pretrain_run(tmp_path / "pre", 8)
    summary = run_dqn_her_from_config(
        config(
            "init=multi_step", f"encoder_path={run}", "finetune=false", "latent_scale=none", f"out_dir={tmp_path / 'a'}"
        )
    )
    assert summary["init"] == "multi_step" and summary["finetune"] is False
    assert summary["env_steps"] >= 120
    assert summary["latent_factor"] is None  # latent_scale=none: the encoder as trained
    scaled = run_dqn_her_from_config(
        config("init=multi_step", f"encoder_path={run}", "latent_scale=unit", f"out_dir={tmp_path / 'b'}")
    )
    assert scaled["latent_factor"] > 0 and scaled["env_steps"] >= 120
    # A fresh encoder (init=none) is scaled the same way: its latents barely vary either.
    fresh = run_dqn_her_from_config(config("init=none", "latent_scale=unit", f"out_dir={tmp_path / 'c'}"))
    assert fresh["latent_factor"] > 1
    # The default, latent_scale=pretrained: a pretrained encoder as with unit (the same factor), a fresh one as built.
    pre = run_dqn_her_from_config(config("init=multi_step", f"encoder_path={run}", f"out_dir={tmp_path / 'd'}"))
    assert pre["latent_factor"] == pytest.approx(scaled["latent_factor"], rel=1e-6)
    kept = run_dqn_her_from_config(config("init=none", f"out_dir={tmp_path / 'e'}"))
    assert kept["latent_factor"] is None


@pytest.mark.parametrize(
    "overrides, error, match",
    [
        (["init=multi_step"], ValueError, "init=multi_step needs encoder_path=RUN_DIR"),
        (["init=both"], ValueError, "init must be none, single_step, multi_step or autoencoder"),
        (["buffer.strategy=last"], ValueError, "unknown HER strategy 'last'"),
        (["latent_scale=big"], ValueError, "latent_scale must be one of none, unit, pretrained"),
        (["autocast=bfloat16"], ValueError, "autocast must be one of auto, bf16"),
    ],
)
def test_bad_input_fails_before_training(tmp_path, overrides, error, match):
    with pytest.raises(error, match=match):
        run_dqn_her_from_config(config(*overrides, f"out_dir={tmp_path / 'x'}"))
    assert not (tmp_path / "x").exists()


def test_encoder_for_another_grid_is_refused(tmp_path):
    run = fake_pretrain_run(tmp_path / "pre20", 20)
    with pytest.raises(ValueError, match=r"trained on observations of shape \(3, 20, 20\).*gives \(3, 8, 8\)"):
        run_dqn_her_from_config(config("init=single_step", f"encoder_path={run}", f"out_dir={tmp_path / 'y'}"))
    assert not (tmp_path / "y").exists()


@pytest.mark.slow
def test_resume_continues_a_run_from_its_checkpoint(tmp_path):

    out = tmp_path / "run"
    first = run_dqn_her_from_config(config("total_steps=60", f"out_dir={out}"))
    saved = load_checkpoint(out / "checkpoint.pt", restore_rng=False)
    assert saved["steps"] == first["env_steps"] >= 60
    with pytest.raises(FileExistsError, match="pass resume=true"):
        run_dqn_her_from_config(config("total_steps=120", f"out_dir={out}"))

    second = run_dqn_her_from_config(config("total_steps=120", "resume=true", f"out_dir={out}"))
    history = json.loads((out / "history.json").read_text())
    # The first run's evaluations are kept and the run goes on from the checkpointed step.
    assert history[: len(saved["history"])] == saved["history"]
    assert second["env_steps"] >= 120 and history[-1]["env_steps"] == second["env_steps"]
    # Epsilon continues its linear schedule (0.9 -> 0.2 over 10,000 steps), not restarting.
    eps = history[-1]["epsilon"]
    assert eps == pytest.approx(0.9 - 0.7 * second["env_steps"] / 10_000, abs=1e-4)
    # The buffer's episodes came back and grew; the networks continued from the saved ones.
    final = load_checkpoint(out / "checkpoint.pt", restore_rng=False)
    # Fewer steps than the checkpoint holds: refused from the folder's marker before anything is
    # written (the finished run keeps its summary and config) ...
    before = {name: (out / name).read_bytes() for name in ("summary.json", "config.yaml")}
    with pytest.raises(FileExistsError, match=r"has done total_steps=120: resume with total_steps >= 120"):
        run_dqn_her_from_config(config("total_steps=60", "resume=true", f"out_dir={out}"))
    assert before == {name: (out / name).read_bytes() for name in before}
    # ... and by the loop itself when the folder's marker does not say (a run from before markers recorded it)
    (out / "summary.json").unlink()
    marker = json.loads((out / ".torchrl_simmetric.json").read_text())
    (out / ".torchrl_simmetric.json").write_text(json.dumps({k: v for k, v in marker.items() if k != "done"}))
    with pytest.raises(ValueError, match=rf"has done {final['steps']} env steps, more than total_steps=60"):
        run_dqn_her_from_config(config("total_steps=60", "resume=true", f"out_dir={out}"))
    n = len(saved["buffer"]["records"])
    assert len(final["buffer"]["records"]) > n
    assert (final["buffer"]["records"][:n] == saved["buffer"]["records"]).all()
    assert second["wall_s"] > history[len(saved["history"]) - 1]["wall_s"]
