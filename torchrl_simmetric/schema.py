"""The recipes' configs, generated from the settings dataclasses: the one copy of each default.

Each recipe's YAML (``configs/<recipe>.yaml``) starts its defaults list with the node stored
here under ``<recipe>_schema`` in Hydra's :class:`~hydra.core.config_store.ConfigStore`, and
then carries only what the recipe sets otherwise (its run folder, an interpolation, a few
documented overrides); the groups and presets override the rest. Every value in these nodes is
read off a settings dataclass (or a function's signature), so a default is written in one place:

- ``collect``: :class:`~torchrl_simmetric.data.CollectionSettings` and
  :func:`~torchrl_simmetric.data.collect_dataset`'s signature;
- ``pretrain``: :class:`~torchrl_simmetric.pretrain.PretrainSettings` and its groups, and
  :data:`PRETRAIN_ANALYSIS`;
- ``dqn_her``: :class:`~torchrl_simmetric.dqn.DQNSettings` and :class:`~torchrl_simmetric.dqn.DQNRun`
  (and :data:`DQN_TOTAL_STEPS`);
- ``reproduce``: :data:`REPRODUCE_DEFAULTS` (their only home: the Python API takes all of them).

The nodes are plain dicts, not typed structured configs: a preset is one file for every recipe
and sets keys of all of them (``preset=cpu`` sets the DQN's budget and the env's size), which a
typed node of one recipe would refuse; a setting's type is checked, with its key named, where it
is read (:mod:`torchrl_simmetric.config`). ``python recipes/<recipe>.py --cfg job`` prints the
whole composed config.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

from hydra.core.config_store import ConfigStore

from torchrl_simmetric.data.dataset import CollectionSettings, collect_dataset
from torchrl_simmetric.dqn.run import DQNRun
from torchrl_simmetric.dqn.settings import DQNSettings
from torchrl_simmetric.pretrain.settings import (
    AutoencoderSettings,
    DataSettings,
    MultiStepSettings,
    PretrainSettings,
    SingleStepSettings,
)

__all__ = [
    "DQN_TOTAL_STEPS",
    "PRETRAIN_ANALYSIS",
    "REPRODUCE_DEFAULTS",
    "SCHEMAS",
    "collect_schema",
    "dqn_her_schema",
    "pretrain_schema",
    "register_configs",
    "reproduce_schema",
]

#: The DQN recipe's env-step budget (the API's :class:`~torchrl_simmetric.dqn.DQNSettings` has none).
DQN_TOTAL_STEPS = 100_000

#: ``recipes/reproduce.py``'s own settings (:class:`~torchrl_simmetric.config.ReproduceSettings`).
REPRODUCE_DEFAULTS: dict[str, Any] = {
    "inits": ["multi_step", "single_step", "none"],  # the DQN inits compared (autoencoder: with autoencoder.steps)
    "seeds": [0, 1, 2, 3, 4],  # paper: 5 seeds
    "n_jobs": 2,  # parallel DQN runs on this machine (joblib launcher)
    # the DQN multirun's Hydra launcher: joblib | submitit_slurm on a cluster (pip install -e ".[cluster]",
    # its options through dqn_overrides) | submitit_local: the same path, the jobs as local processes
    "launcher": "joblib",
    "pretrain_overrides": [],  # extra overrides for recipes/pretrain.py
    "dqn_overrides": [],  # extra overrides for recipes/dqn_her.py
    "seed": 0,  # of the pretraining run (unused with pretrain_per_seed)
    # true: each DQN seed's pretrained inits start from a pretraining of their own with that seed
    # (pretrain_<seed>/), so that the seeds vary the pretraining too; false: one, shared (pretrain/)
    "pretrain_per_seed": False,
}

#: The pretraining recipe's analysis of its encoders (``pretrain.analysis``): lighter than the
#: analysis CLI's defaults (``python -m torchrl_simmetric.analysis``), so that it adds minutes,
#: not tens of minutes, to a CPU run.
PRETRAIN_ANALYSIS: dict[str, Any] = {
    "enabled": True,  # attention maps, the corridor's t-SNE and phi's yardstick after training
    "num_states": 48,  # states for the attention maps (each costs H*W encoder passes)
    "tsne_states": 600,  # corridor states for the t-SNE
    "exact_states": 4,  # Nav2D: states of phi's yardstick against the exact metric of eq. 2 (0: skip)
    "exact_cells_per_distance": 2,  # cells per L1 distance 1-8 in each of those states
    "yardstick_every": 100,  # Nav2D: the yardstick every N phi steps, against one exact solve (0: off)
    "invariance_states": 256,  # env.distractors > 0: states of the invariance score (docs/distractors.md)
    "invariance_walks": 16,  # coupled walks per state of the exact metric's invariance on psi
}


def _defaults(cls, *names: str) -> dict[str, Any]:
    """The defaults of ``cls``'s fields ``names`` (all with a default when none are named)."""
    instance_defaults = {}
    for f in dataclasses.fields(cls):
        if names and f.name not in names:
            continue
        if f.default is not dataclasses.MISSING:
            instance_defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            instance_defaults[f.name] = f.default_factory()
    return {name: instance_defaults[name] for name in (names or instance_defaults)}


def _group(cls) -> dict[str, Any]:
    """A settings group (e.g. ``single_step``) as a config node: every field, as a plain value."""
    return {key: dict(value) if isinstance(value, dict) else value for key, value in _defaults(cls).items()}


def collect_schema() -> dict[str, Any]:
    """``configs/collect.yaml``'s defaults: the collection settings and ``collect_dataset``'s."""
    signature = inspect.signature(collect_dataset).parameters
    return {
        **_defaults(CollectionSettings, "num_transitions", "epsilon", "num_envs", "frames_per_batch"),
        **{name: signature[name].default for name in ("seed", "device", "overwrite", "progress")},
    }


def pretrain_schema() -> dict[str, Any]:
    """``configs/pretrain.yaml``'s defaults: :class:`~torchrl_simmetric.pretrain.PretrainSettings`'."""
    return {
        **_defaults(DataSettings, "dataset", "num_transitions", "epsilon", "num_envs", "frames_per_batch"),
        **_defaults(PretrainSettings, "batch_size", "side_by_side"),
        "single_step": _group(SingleStepSettings),
        "multi_step": _group(MultiStepSettings),
        "autoencoder": _group(AutoencoderSettings),
        **_defaults(PretrainSettings, "autocast", "log_every", "checkpoint_every", "logger"),
        "analysis": dict(PRETRAIN_ANALYSIS),
        **_defaults(PretrainSettings, "seed", "device", "resume", "progress"),
    }


def dqn_her_schema() -> dict[str, Any]:
    """``configs/dqn_her.yaml``'s defaults: :class:`~torchrl_simmetric.dqn.DQNSettings`' and
    :class:`~torchrl_simmetric.dqn.DQNRun`'s, in the recipe's groups."""
    d = _defaults(DQNSettings)
    return {
        **_defaults(DQNRun, "init", "encoder_path", "finetune", "latent_scale"),
        "total_steps": DQN_TOTAL_STEPS,
        "collector": {"num_envs": d["num_envs"], "steps_per_batch": d["steps_per_batch"]},
        "updates_per_step": d["updates_per_step"],
        "batch_size": d["batch_size"],
        "autocast": d["autocast"],
        "lr": d["lr"],
        "gamma": d["gamma"],
        "tau": d["tau"],
        "exploration": {
            "eps_init": d["eps_init"],
            "eps_end": d["eps_end"],
            "eps_steps": d["eps_steps"],
            "schedule": d["eps_schedule"],
        },
        "buffer": {
            "capacity": d["capacity"],
            "strategy": d["strategy"],
            "her_ratio": d["her_ratio"],
            "her_mode": d["her_mode"],
        },
        "warmup_steps": d["warmup_steps"],
        "eval": {"every": d["eval_every"], "episodes": d["eval_episodes"]},
        **_defaults(DQNRun, "logger", "resume"),
        **_defaults(DQNSettings, "seed", "device"),
        "progress": DQNRun.progress,
    }


def reproduce_schema() -> dict[str, Any]:
    """``configs/reproduce.yaml``'s defaults: :data:`REPRODUCE_DEFAULTS`, then the run keys."""
    return {**REPRODUCE_DEFAULTS, "device": "cpu", "progress": True}


SCHEMAS = {  # recipe -> its node
    "collect": collect_schema,
    "pretrain": pretrain_schema,
    "dqn_her": dqn_her_schema,
    "reproduce": reproduce_schema,
}


def register_configs() -> None:
    """Store each recipe's node as ``<recipe>_schema`` in Hydra's ConfigStore (idempotent;
    :mod:`torchrl_simmetric.config` calls it on import, before any recipe composes)."""
    store = ConfigStore.instance()
    for recipe, schema in SCHEMAS.items():
        store.store(name=f"{recipe}_schema", node=schema())
