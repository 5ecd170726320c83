"""The recipes' YAML and the settings dataclasses agree: every YAML key reaches a settings field,
and the base YAML's values are the dataclasses' defaults (the groups and presets override them)."""

import copy
import dataclasses
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_simmetric.config import dqn_settings_from_config, pretrain_settings_from_config
from torchrl_simmetric.data import CollectionSettings
from torchrl_simmetric.dqn import DQNRun, DQNSettings
from torchrl_simmetric.pretrain import DataSettings, PretrainSettings

ROOT = Path(__file__).resolve().parents[1]

#: Keys a recipe reads itself, not through the settings (what reads each).
READ_ELSEWHERE = {
    "out_dir": "open_run_dir (the run folder)",
    "analysis": "recipes/pretrain.py (analyse_run)",
    "overwrite": "recipes/collect.py",
}
#: Where the recipe's value and the Python API's default differ on purpose (the reason).
RECIPE_DEFAULTS = {
    ("dqn_her", "eval_every"): "the API evaluates every 1,000 steps for short runs; the recipe every 5,000",
    ("dqn_her", "autocast"): "the API runs fp32 unless asked (None); the recipe picks by the CPU (auto)",
}


def _compose(name, overrides=()):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(name, overrides=list(overrides))


def _settings(name, cfg):
    """Everything a recipe's settings hold, minus the recorded config (which holds every key)."""
    if name == "pretrain":
        objects = [pretrain_settings_from_config(cfg)]
    else:
        objects = list(dqn_settings_from_config(cfg))
    out = {}
    for obj in objects:
        for key, value in dataclasses.asdict(obj).items():
            if key != "config":
                out[f"{type(obj).__name__}.{key}"] = str(value) if isinstance(value, torch.device) else value
    return out


def _leaves(node, prefix=""):
    for key, value in node.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _leaves(value, path + ".")
        else:
            yield path, value


def _perturbed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 if value else 0.5
    if isinstance(value, list):
        return [*value, value[-1]] if value else [1]
    return "perturbed" if value is None or isinstance(value, str) else None


@pytest.mark.parametrize("name", ["pretrain", "dqn_her"])
def test_every_yaml_key_reaches_a_setting(name):
    cfg = _compose(name)
    base = _settings(name, cfg)
    unread = []
    for key, value in _leaves(OmegaConf.to_container(cfg, resolve=False)):
        if key.split(".")[0] in READ_ELSEWHERE or key == "env.name":
            continue  # env.name picks the env group and its codec: not a free value
        if name == "dqn_her" and key == "env.dataset_epsilon":
            continue  # the env group's offline-data epsilon: read by collection and pretraining only
        changed = copy.deepcopy(cfg)
        OmegaConf.update(changed, key, _perturbed(value), merge=False)
        try:
            reached = _settings(name, changed) != base
        except (ValueError, TypeError):
            reached = True  # refused by the setting that reads it
        if not reached:
            unread.append(key)
    assert not unread, f"{name}.yaml keys that reach no setting (give each a field, or drop it): {unread}"


def _defaults_differ(obj, default, prefix=""):
    for field in dataclasses.fields(obj):
        mine, theirs = getattr(obj, field.name), getattr(default, field.name)
        if field.name == "config":
            continue
        if dataclasses.is_dataclass(mine):
            yield from _defaults_differ(mine, theirs, f"{prefix}{field.name}.")
        elif (str(mine) if isinstance(mine, torch.device) else mine) != theirs:
            yield f"{prefix}{field.name}", mine, theirs


def test_the_base_yaml_holds_the_dataclasses_defaults():
    # pretrain.yaml without its objective group (which overrides multi_step for the Nav2D default)
    settings = pretrain_settings_from_config(_compose("pretrain", ["~objective"]))
    reference = PretrainSettings(data=DataSettings(env_kwargs=settings.data.env_kwargs), encoder=settings.encoder)
    drift = list(_defaults_differ(settings, reference))
    dqn, run = dqn_settings_from_config(_compose("dqn_her"))
    drift += [
        d
        for d in _defaults_differ(dqn, DQNSettings(env_kwargs=dqn.env_kwargs, total_steps=100_000))
        if ("dqn_her", d[0]) not in RECIPE_DEFAULTS
    ]
    drift += list(_defaults_differ(run, DQNRun(encoder=run.encoder)))
    collect = _compose("collect")
    drift += [
        (key, collect[key], getattr(CollectionSettings(), key))
        for key in ("num_transitions", "epsilon", "num_envs", "frames_per_batch")
        if collect[key] != getattr(CollectionSettings(), key)
    ]
    assert not drift, "YAML values that differ from the settings' defaults (key, yaml, dataclass): " + repr(drift)
