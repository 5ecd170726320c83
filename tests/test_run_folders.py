"""A run folder knows what it is: a marker (recipe, format, settings hash), resumes that refuse
another recipe's folder or other settings (naming each key with both values), and a summary
that marks the run finished only when it carries the hash its marker records."""

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch
from conftest import tiny_reproduce_settings
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchrl_simmetric
from torchrl_simmetric.config import run_dqn_her_from_config
from torchrl_simmetric.folders import (
    FolderError,
    check_resume,
    finished_summary,
    open_run_folder,
    read_marker,
    run_settings,
    settings_hash,
    stamp_summary,
)
from torchrl_simmetric.reproduce import run_reproduce

ROOT = Path(__file__).resolve().parents[1]
TINY_DQN = [
    "env.grid_size=6",
    "env.num_obstacles=0",
    "env.min_goal_dist=3",
    "env.max_steps=12",
    "encoder.latent_dim=8",
    "encoder.hidden_channels=[4,4,4,4,4]",
    "total_steps=40",
    "warmup_steps=16",
    "eval.every=40",
    "eval.episodes=2",
    "logger=none",
    "progress=false",
]


def dqn_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("dqn_her", overrides=[*TINY_DQN, *overrides])


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "dqn"
    summary = run_dqn_her_from_config(dqn_cfg(f"out_dir={out}"))
    return out, summary


def test_a_finished_run_records_its_recipe_settings_and_hash(dqn_run):
    out, summary = dqn_run
    marker = read_marker(out)
    assert marker["kind"] == "dqn_her" and marker["format_version"] == 1
    config = OmegaConf.to_container(dqn_cfg(f"out_dir={out}"), resolve=True)
    assert marker["settings_hash"] == settings_hash(run_settings(config)) == summary["settings_hash"]
    assert summary["version"] == torchrl_simmetric.__version__
    assert "gamma" in marker["settings"] and "total_steps" not in marker["settings"]  # steps only extend
    assert finished_summary(out, "dqn_her", config)["env_steps"] == summary["env_steps"]


@pytest.mark.parametrize(
    "override, key",
    [("gamma=0.9", "gamma"), ("lr=0.001", "lr"), ("batch_size=16", "batch_size"), ("seed=3", "seed")],
)
def test_resuming_with_settings_that_change_results_is_refused_naming_them(dqn_run, override, key):
    out, _ = dqn_run
    before = snapshot(out)
    with pytest.raises(FolderError, match=rf"other settings that change its results:\n  {key}: .* there, .* now"):
        run_dqn_her_from_config(dqn_cfg(f"out_dir={out}", "resume=true", override))
    assert snapshot(out) == before  # nothing written


def test_resuming_another_recipes_folder_is_refused_and_leaves_it_intact(dqn_run, tmp_path):
    out, _ = dqn_run
    pretrain = tmp_path / "pretrain_run"
    open_run_folder(pretrain, "pretrain", {"batch_size": 128, "single_step": {"lr": 5e-4}}, resume=False)
    (pretrain / "summary.json").write_text("{}")
    before = snapshot(pretrain)
    with pytest.raises(FolderError, match="holds a pretrain run, not a dqn_her run"):
        run_dqn_her_from_config(dqn_cfg(f"out_dir={pretrain}", "resume=true"))
    assert snapshot(pretrain) == before
    with pytest.raises(FolderError, match="holds a dqn_her run, not a pretrain run"):
        open_run_folder(out, "pretrain", {"batch_size": 128}, resume=True)


def test_a_run_from_before_markers_is_judged_by_its_config_yaml(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "config.yaml").write_text("encoder_path: null\nbuffer:\n  capacity: 10\ngamma: 0.99\ntotal_steps: 5\n")
    open_run_folder(old, "dqn_her", {"buffer": {"capacity": 10}, "gamma": 0.99, "total_steps": 9}, resume=True)
    with pytest.raises(FolderError, match="gamma: 0.99 there, 0.5 now"):
        open_run_folder(old, "dqn_her", {"buffer": {"capacity": 10}, "gamma": 0.5}, resume=True)
    # a setting added since (absent from the record) is not compared: its default keeps the old behaviour
    open_run_folder(old, "dqn_her", {"buffer": {"capacity": 10, "her_mode": "sample"}, "gamma": 0.99}, resume=True)


def test_a_resumed_run_is_unfinished_until_it_writes_its_summary(tmp_path):
    config = {"gamma": 0.99, "total_steps": 10, "buffer": {"capacity": 4}}
    run = open_run_folder(tmp_path / "r", "dqn_her", config, resume=False)
    (run / "summary.json").write_text(json.dumps(stamp_summary(run, {"env_steps": 10, "config": config})))
    assert finished_summary(run, "dqn_her", config) is not None
    more = {**config, "total_steps": 20}  # extends the run: allowed, and not finished yet
    assert finished_summary(run, "dqn_her", more) is None
    open_run_folder(run, "dqn_her", more, resume=True)
    assert not (run / "summary.json").exists() and (run / "summary.previous.json").exists()
    assert finished_summary(run, "dqn_her", more) is None  # interrupted here: reads as unfinished
    (run / "summary.json").write_text(json.dumps({"env_steps": 20, "config": more}))  # no hash: stale writer
    assert finished_summary(run, "dqn_her", more) is None


def test_a_summary_records_the_thread_count_its_numbers_depend_on(tmp_path):
    # float reductions are ordered by the number of threads: the count is part of what repeats a run
    run = open_run_folder(tmp_path / "r", "dqn_her", {"gamma": 0.99}, resume=False)
    before = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            assert stamp_summary(run, {"env_steps": 1})["threads"] == threads
    finally:
        torch.set_num_threads(before)


def test_a_summary_names_the_cpu_it_was_measured_on(tmp_path):
    run = open_run_folder(tmp_path / "r", "dqn_her", {"gamma": 0.99}, resume=False)
    cpu = stamp_summary(run, {"env_steps": 1})["cpu"]
    with open("/proc/cpuinfo") as f:  # read here independently: the first model name and flags
        lines = [line.split(":", 1) for line in f if ":" in line]
    name = next(v.strip() for k, v in lines if k.strip() == "model name")
    flags = next(v.split() for k, v in lines if k.strip() == "flags")
    assert cpu.startswith(f"{name} ({len(os.sched_getaffinity(0))} cores; ")
    assert ("avx512_bf16" in cpu) == ("avx512_bf16" in flags) and ("avx2" in cpu) == ("avx2" in flags)


def test_a_new_run_is_refused_in_a_folder_that_holds_one(dqn_run):
    out, _ = dqn_run
    with pytest.raises(FolderError, match="already holds a run: pass resume=true"):
        run_dqn_her_from_config(dqn_cfg(f"out_dir={out}"))


def pretrain_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("pretrain", overrides=list(overrides))


@pytest.mark.slow
def test_reproduce_judges_pretrain_overrides_by_the_settings_they_compose(tmp_path, capfd):
    """The reproduce root accepts other pretraining override strings; its pretraining folder
    refuses those that compose other settings (before it writes anything) and accepts another
    spelling of the same settings."""
    root, pretrain_dir = tmp_path / "rep", tmp_path / "rep" / "pretrain"

    def reproduce_config(overrides):
        return {"inits": ["multi_step"], "seeds": [0], "pretrain_overrides": list(overrides), "seed": 0}

    def stage_settings(overrides):  # what reproduce's pretraining stage composes
        cfg = pretrain_cfg("seed=0", f"out_dir={pretrain_dir}", "resume=true", "progress=false", *overrides)
        return run_settings(OmegaConf.to_container(cfg, resolve=True))

    open_run_folder(root, "reproduce", reproduce_config(["multi_step.steps=5"]), resume=False)
    cfg = pretrain_cfg("seed=0", f"out_dir={pretrain_dir}", "resume=false", "progress=false", "multi_step.steps=5")
    open_run_folder(pretrain_dir, "pretrain", OmegaConf.to_container(cfg, resolve=True), resume=False)
    (pretrain_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    before = snapshot(root)

    gamma = cfg.multi_step.gamma  # the default, spelled out: the same settings
    same = ["multi_step.steps=5", f"multi_step.gamma={gamma}"]
    open_run_folder(root, "reproduce", reproduce_config(same), resume=True)
    check_resume(pretrain_dir, "pretrain", stage_settings(same))

    other = ["multi_step.steps=5", "multi_step.gamma=0.5"]
    config_yaml = OmegaConf.to_yaml(OmegaConf.create(reproduce_config(other)))
    settings = tiny_reproduce_settings(  # an init that reads an encoder: the pretraining stage runs
        root, inits=("multi_step",), pretrain_overrides=tuple(other), config_yaml=config_yaml
    )
    with pytest.raises(subprocess.CalledProcessError):
        run_reproduce(settings)
    assert f"multi_step.gamma: {gamma!r} there, 0.5 now" in capfd.readouterr().err
    after = snapshot(root)
    assert after.keys() == before.keys() and all(
        after[k] == before[k] for k in before if k != ".torchrl_simmetric.json"
    )


@pytest.mark.slow
def test_a_dataset_folder_or_a_stranger_folder_is_never_claimed_as_a_run(tmp_path, monkeypatch):
    from torchrl_simmetric.data import CollectionSettings, collect_dataset

    data = collect_dataset(
        tmp_path / "data",
        CollectionSettings(
            env_kwargs={"grid_size": 6, "num_obstacles": 0, "min_goal_dist": 3}, num_transitions=64, num_envs=8
        ),
        progress=False,
        config={"note": "a recipe's config"},
    )
    before = snapshot(data)
    with pytest.raises(FolderError, match="holds a dataset run, not a pretrain run"):
        open_run_folder(data, "pretrain", {"batch_size": 4}, resume=True)
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.md").write_text("mine")
    with pytest.raises(FolderError, match=r"not a torchrl-simmetric run \(notes.md\)"):
        open_run_folder(stranger, "dqn_her", {"gamma": 0.99}, resume=True)
    assert snapshot(data) == before and snapshot(stranger) == {"notes.md": b"mine"}
    # files a user added to a dataset folder are not deleted by overwrite
    (data / "analysis.ipynb").write_text("{}")
    with pytest.raises(FileExistsError, match="files it did not write .analysis.ipynb"):
        collect_dataset(
            data,
            CollectionSettings(
                env_kwargs={"grid_size": 6, "num_obstacles": 0, "min_goal_dist": 3}, num_transitions=64, num_envs=8
            ),
            overwrite=True,
            progress=False,
        )
    assert (data / "analysis.ipynb").exists()


def test_a_dqn_run_from_before_markers_is_told_from_a_pretraining_by_its_own_keys(tmp_path):
    old = tmp_path / "old_dqn"
    old.mkdir()
    # preset=paper puts single_step into every recipe's config: the DQN's own encoder_path tells it apart
    (old / "config.yaml").write_text("encoder_path: null\nsingle_step:\n  lr: 0.0002\ngamma: 0.99\n")
    config = {"encoder_path": None, "single_step": {"lr": 0.0002}, "gamma": 0.99}
    open_run_folder(old, "dqn_her", config, resume=True)


def test_folder_settings_are_compared_as_absolute_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = open_run_folder(tmp_path / "r", "dqn_her", {"encoder_path": "outputs/pre", "gamma": 0.9}, resume=False)
    open_run_folder(run, "dqn_her", {"encoder_path": "./outputs/pre", "gamma": 0.9}, resume=True)


def test_a_run_from_before_a_setting_existed_resumes_only_with_its_old_value(tmp_path):
    from torchrl_simmetric.folders import check_resume

    old = {"env": {"grid_size": 8, "num_obstacles": 3}, "seed": 0, "lr": 1e-4}  # made before env.distractors
    run = tmp_path / "run"
    open_run_folder(run, "dqn_her", old, resume=False)
    check_resume(run, "dqn_her", run_settings({**old, "env": {**old["env"], "distractors": 0}}))
    with pytest.raises(FolderError, match=r"env.distractors: 0 there, 2 now"):
        check_resume(run, "dqn_her", run_settings({**old, "env": {**old["env"], "distractors": 2}}))
    check_resume(run, "dqn_her", run_settings({**old, "some_later_key": 5}))  # unknown additions: not compared
