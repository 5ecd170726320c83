"""One source for every setting: each recipe's defaults are the settings dataclasses' (the
ConfigStore nodes of torchrl_simmetric/schema.py); its YAML and the presets and groups carry only
overrides of keys those nodes have, and every key reaches a settings field."""

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_simmetric.config import dqn_settings_from_config, pretrain_settings_from_config
from torchrl_simmetric.data import CollectionSettings
from torchrl_simmetric.dqn import DQNRun, DQNSettings
from torchrl_simmetric.pretrain import DataSettings, PretrainSettings, SingleStepSettings
from torchrl_simmetric.schema import SCHEMAS

ROOT = Path(__file__).resolve().parents[1]

#: Keys a recipe reads itself, not through the settings (what reads each).
READ_ELSEWHERE = {
    "out_dir": "open_run_dir (the run folder)",
    "analysis": "recipes/pretrain.py (analyse_run)",
    "overwrite": "recipes/collect.py",
}
#: Where the recipe's value and the Python API's default differ on purpose (the reason): the
#: settings' field, and the recipe YAML's key that overrides it.
RECIPE_DEFAULTS = {
    ("dqn_her", "eval_every"): "the API evaluates every 1,000 steps for short runs; the recipe every 5,000",
    ("dqn_her", "autocast"): "the API runs fp32 unless asked (None); the recipe picks by the CPU (auto)",
}
#: The keys a recipe's own YAML may set: the overrides above, the env's data epsilon, the run folder.
YAML_OVERRIDES = {
    "collect": {"epsilon", "out_dir"},
    "pretrain": {"epsilon", "out_dir"},
    "dqn_her": {"eval.every", "autocast", "out_dir"},
    "reproduce": {"out_dir"},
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


def _yaml_leaves(path: Path) -> dict:
    raw = yaml.safe_load(path.read_text()) or {}
    return dict(_leaves({k: v for k, v in raw.items() if k not in ("defaults", "hydra")}))


@pytest.mark.parametrize("recipe", sorted(SCHEMAS))
def test_a_recipe_yaml_holds_no_second_copy_of_a_default(recipe):
    schema = dict(_leaves(SCHEMAS[recipe]()))
    mine = _yaml_leaves(ROOT / "configs" / f"{recipe}.yaml")
    assert set(mine) == YAML_OVERRIDES[recipe], "a recipe YAML sets only its documented overrides"
    for key, value in mine.items():
        if key in schema:
            assert value != schema[key], f"{recipe}.yaml repeats the default of {key} ({value!r}): drop the line"


def _group_files():
    for folder in ("preset", "objective"):
        for path in sorted((ROOT / "configs" / folder).glob("*.yaml")):
            yield pytest.param(path, id=f"{folder}/{path.stem}")


@pytest.mark.parametrize("path", list(_group_files()))
def test_every_preset_and_objective_key_has_a_field(path):
    known = set()
    for recipe, schema in SCHEMAS.items():
        known |= {key for key, _ in _leaves(schema())}
        known |= YAML_OVERRIDES[recipe]
    for group in ("env", "encoder"):  # the groups' own files: their keys are the constructors'
        for file in (ROOT / "configs" / group).glob("*.yaml"):
            known |= {f"{group}.{key}" for key in _yaml_leaves(file)}
    unknown = sorted(set(_yaml_leaves(path)) - known)
    assert not unknown, f"{path.name} sets keys no recipe has (give each a field, or drop it): {unknown}"


@pytest.mark.slow
def test_cfg_job_prints_the_whole_composed_config():
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "pretrain.py"), "--cfg", "job", "preset=cpu"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    ).stdout
    printed = dict(_leaves(yaml.safe_load(out)))
    missing = [key for key, _ in _leaves(SCHEMAS["pretrain"]()) if key not in printed]
    assert not missing, missing
    assert printed["env.grid_size"] == 10  # the preset's
    assert printed["single_step.lr"] == SingleStepSettings.lr  # the dataclass's


def _constructor_defaults(cls) -> dict:
    import inspect

    return {
        name: list(p.default) if isinstance(p.default, tuple) else p.default
        for name, p in inspect.signature(cls.__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


def test_the_env_groups_and_the_nav2d_encoder_hold_their_constructors_defaults():
    """configs/env/<env>.yaml lists the env's arguments (and encoder/nav2d.yaml the encoder's, whose
    defaults are Nav2D's): each value must be the constructor's own default, so that the Python API
    and the recipes build the same env (the point mass's encoder group is its own architecture)."""
    from torchrl_simmetric.envs import EgocentricPointMassEnv, Nav2DEnv
    from torchrl_simmetric.modules.encoder import CoordConvEncoder

    groups = {"env/nav2d": Nav2DEnv, "env/point_mass": EgocentricPointMassEnv, "encoder/nav2d": CoordConvEncoder}
    own = {"name", "dataset_epsilon", "data_init"}  # not constructor arguments (read by the recipes)
    drift = []
    for group, cls in groups.items():
        defaults = _constructor_defaults(cls)
        for key, value in _yaml_leaves(ROOT / "configs" / f"{group}.yaml").items():
            if key not in own and defaults.get(key, "<no such argument>") != value:
                drift.append((group, key, value, defaults.get(key, "<no such argument>")))
    assert not drift, "group values that differ from the constructor's default (group, key, yaml, code): " + repr(drift)
