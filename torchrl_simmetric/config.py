"""Helpers shared by the Hydra recipes (config -> objects)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_simmetric.data import CollectionSettings, collect_dataset
from torchrl_simmetric.dqn import DQNRun, DQNSettings, run_dqn_her
from torchrl_simmetric.folders import finished_summary, open_run_folder
from torchrl_simmetric.pretrain import (
    AutoencoderSettings,
    DataSettings,
    MultiStepSettings,
    PretrainSettings,
    SingleStepSettings,
    run_pretraining,
)
from torchrl_simmetric.schema import register_configs
from torchrl_simmetric.utils import atomic_write_text

register_configs()  # each recipe's defaults (<recipe>_schema), before any recipe composes

__all__ = [
    "collect_from_config",
    "dqn_settings_from_config",
    "env_kwargs",
    "list_override",
    "open_run_dir",
    "pretrain_settings_from_config",
    "resolve_device",
    "run_dqn_her_from_config",
    "run_pretraining_from_config",
    "to_yaml",
]

#: Keys of an ``env`` config group that are not constructor arguments.
_ENV_META_KEYS = ("name", "dataset_epsilon")


def _flag(cfg: DictConfig, key: str) -> bool:
    """``cfg``'s ``key`` as a bool, or a ``ValueError`` that names the key and the value given."""
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, bool):
        raise ValueError(f"{key} must be true or false, got {value!r} (e.g. {key}=true).")
    return value


def _typed(cfg: DictConfig, key: str, kind: type, prefix: str = ""):
    """``cfg``'s ``key`` as ``kind`` (int or float), or a ``ValueError`` that names the key (as
    the command line spells it: ``prefix + key``) and the value given."""
    value = OmegaConf.select(cfg, key)
    name = prefix + key
    if isinstance(value, str):  # e.g. an ${oc.env:...} interpolation: a number written as text
        try:
            value = int(value) if kind is int else float(value)
        except ValueError:
            pass
    if kind is int:
        integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        if isinstance(value, bool) or not integral:
            raise ValueError(f"{name} must be an integer, got {value!r} (e.g. {name}=1000).")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r} (e.g. {name}=0.5).")
    return float(value)


def env_kwargs(env_cfg: DictConfig | dict) -> dict[str, Any]:
    """The env constructor arguments of an ``env`` config group (drops ``name`` and
    ``dataset_epsilon``)."""
    cfg = OmegaConf.to_container(env_cfg, resolve=True) if isinstance(env_cfg, DictConfig) else dict(env_cfg)
    return {k: v for k, v in cfg.items() if k not in _ENV_META_KEYS}


def list_override(key: str, overrides: list[str]) -> str:
    """One Hydra command-line override that sets ``key`` to a list of override strings, e.g.
    ``list_override("dqn_overrides", ["total_steps=80"])`` -> ``dqn_overrides=["total_steps=80"]``
    (how ``recipes/reproduce.py`` takes the overrides it passes on to the other recipes)."""
    return f"{key}=[" + ",".join(f'"{o}"' for o in overrides) + "]"


def resolve_device(device: str | None) -> torch.device:
    """``"auto"`` -> CUDA if available else CPU; otherwise the named device, checked."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be cpu, cuda, cuda:N or auto, got {device!r}.") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device} was requested but CUDA is not available: use device=cpu.")
    return dev


def to_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)


def open_run_dir(cfg: DictConfig, *, kind: str, resume_needs_run: bool = False):
    """The recipe's ``out_dir``, claimed for a ``kind`` run (``"pretrain"``, ``"dqn_her"``) with
    the resolved config written into it (:func:`torchrl_simmetric.folders.open_run_folder`). A
    folder that already holds a run is refused unless ``cfg.resume``, and then unless it holds a
    run of that kind with the same results-deciding settings; with ``resume_needs_run``,
    ``resume=true`` on a folder that holds no run (no ``config.yaml``) is refused too. Nothing is
    written before every check has passed."""
    run_dir = Path(cfg.out_dir)
    if cfg.resume and resume_needs_run and not (run_dir / "config.yaml").exists():
        raise FileNotFoundError(
            f"resume=true, but {run_dir} holds no run to continue (no config.yaml, no checkpoints): check "
            "out_dir, or drop resume=true to start a new run there."
        )
    config = OmegaConf.to_container(cfg, resolve=True)
    text = to_yaml(cfg)
    open_run_folder(run_dir, kind, config, resume=bool(cfg.resume))
    atomic_write_text(run_dir / "config.yaml", text)
    return run_dir


def collect_from_config(cfg: DictConfig, out_dir, *, overwrite: bool, device: torch.device | None = None):
    """Collect a dataset with a recipe config's collection keys (``env``, ``num_transitions``,
    ``epsilon``, ``num_envs``, ``frames_per_batch``, ``seed``, ``progress``), recording the
    resolved config in the folder (``recipes/collect.py``; ``recipes/pretrain.py`` collects through
    :func:`pretrain_settings_from_config`'s ``data``)."""

    settings = CollectionSettings(
        env_name=cfg.env.name,
        env_kwargs=env_kwargs(cfg.env),
        num_transitions=_typed(cfg, "num_transitions", int),
        epsilon=_typed(cfg, "epsilon", float),
        num_envs=_typed(cfg, "num_envs", int),
        frames_per_batch=_typed(cfg, "frames_per_batch", int),
    )
    return collect_dataset(
        out_dir,
        settings,
        seed=_typed(cfg, "seed", int),
        device=device if device is not None else resolve_device(cfg.device),
        overwrite=overwrite,
        progress=bool(cfg.progress),
        config=OmegaConf.to_container(cfg, resolve=True),
    )


def dqn_settings_from_config(cfg: DictConfig) -> tuple[DQNSettings, DQNRun]:
    """The loop's settings and the run's, from a ``configs/dqn_her.yaml`` config: the one place
    where the DQN recipe's config is read. Nothing is checked here but the device: each setting
    is checked by the part that uses it."""
    settings = DQNSettings(
        env_name=cfg.env.name,
        env_kwargs=env_kwargs(cfg.env),
        total_steps=_typed(cfg, "total_steps", int),
        num_envs=_typed(cfg, "collector.num_envs", int),
        steps_per_batch=_typed(cfg, "collector.steps_per_batch", int),
        updates_per_step=_typed(cfg, "updates_per_step", float),
        batch_size=_typed(cfg, "batch_size", int),
        lr=_typed(cfg, "lr", float),
        gamma=_typed(cfg, "gamma", float),
        tau=_typed(cfg, "tau", float),
        eps_init=_typed(cfg, "exploration.eps_init", float),
        eps_end=_typed(cfg, "exploration.eps_end", float),
        eps_steps=_typed(cfg, "exploration.eps_steps", int),
        eps_schedule=str(cfg.exploration.schedule),
        capacity=_typed(cfg, "buffer.capacity", int),
        strategy=cfg.buffer.strategy,
        her_ratio=_typed(cfg, "buffer.her_ratio", float),
        her_mode=str(cfg.buffer.her_mode),
        warmup_steps=_typed(cfg, "warmup_steps", int),
        eval_every=_typed(cfg, "eval.every", int),
        eval_episodes=_typed(cfg, "eval.episodes", int),
        seed=_typed(cfg, "seed", int),
        device=resolve_device(cfg.device),
        autocast=cfg.autocast,
    )
    run = DQNRun(
        init=cfg.init,
        encoder_path=cfg.encoder_path,
        encoder=OmegaConf.to_container(cfg.encoder, resolve=True),
        finetune=bool(cfg.finetune),
        latent_scale=cfg.latent_scale,
        logger=cfg.logger,
        progress=bool(cfg.progress),
        resume=bool(cfg.resume),
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    return settings, run


def run_dqn_her_from_config(cfg: DictConfig) -> dict:
    """``recipes/dqn_her.py``: :func:`~torchrl_simmetric.dqn.run_dqn_her` on a
    ``configs/dqn_her.yaml`` config, in the run folder ``cfg.out_dir``
    (:func:`open_run_dir`); returns the summary."""
    settings, run = dqn_settings_from_config(cfg)
    if cfg.resume:  # a finished run with these settings: nothing to do (a rerun sweep relies on it)
        done = finished_summary(cfg.out_dir, "dqn_her", OmegaConf.to_container(cfg, resolve=True))
        if done is not None:
            print(f"{cfg.out_dir} holds this run, finished: nothing to do", flush=True)
            return done
    return run_dqn_her(settings, run, open_run_dir=lambda: open_run_dir(cfg, kind="dqn_her"))


def pretrain_settings_from_config(cfg: DictConfig) -> PretrainSettings:
    """The pretraining's settings from a ``configs/pretrain.yaml`` config: the one place where
    the pretraining recipe's config is read (but its ``analysis`` group and ``out_dir``, which
    ``recipes/pretrain.py`` and :func:`open_run_dir` use as they are). Nothing is checked here
    but the device: each setting is checked by the part that uses it (see
    :class:`~torchrl_simmetric.pretrain.PretrainSettings`)."""
    ss, ms = cfg.single_step, cfg.multi_step
    data = DataSettings(
        env_name=cfg.env.name,
        env_kwargs=env_kwargs(cfg.env),
        dataset=cfg.dataset,
        num_transitions=_typed(cfg, "num_transitions", int),
        epsilon=_typed(cfg, "epsilon", float),
        num_envs=_typed(cfg, "num_envs", int),
        frames_per_batch=_typed(cfg, "frames_per_batch", int),
    )
    single_step = SingleStepSettings(
        steps=_typed(ss, "steps", int, "single_step."),
        lr=_typed(ss, "lr", float, "single_step."),
        forward_coef=_typed(ss, "forward_coef", float, "single_step."),
        head_inputs=str(ss.head_inputs),
        stop_accuracy=ss.stop_accuracy,
        from_run=ss.from_run,
    )
    multi_step = MultiStepSettings(
        steps=_typed(ms, "steps", int, "multi_step."),
        lr=_typed(ms, "lr", float, "multi_step."),
        tau=_typed(ms, "tau", float, "multi_step."),
        gamma=_typed(ms, "gamma", float, "multi_step."),
        action_reduction=ms.action_reduction,
        pairs=ms.pairs,
        distance_loss=ms.distance_loss,
        transition=ms.transition,
        targets=ms.targets,
        walk_steps=_typed(ms, "walk_steps", int, "multi_step."),
        walk_groups=_typed(ms, "walk_groups", int, "multi_step."),
        init=ms.init,
        reset_model_every=ms.reset_model_every,
        partners=dict(ms.partners or {}),
        partner_rows=ms.partner_rows,
        partner_loss=ms.partner_loss,
        relative_floor=_typed(ms, "relative_floor", float, "multi_step."),
        base_scale=ms.base_scale,
        autocast=ms.autocast,
    )
    autoencoder = AutoencoderSettings(
        steps=_typed(cfg.autoencoder, "steps", int, "autoencoder."),
        lr=_typed(cfg.autoencoder, "lr", float, "autoencoder."),
    )
    return PretrainSettings(
        data=data,
        encoder=OmegaConf.to_container(cfg.encoder, resolve=True),
        single_step=single_step,
        multi_step=multi_step,
        autoencoder=autoencoder,
        batch_size=_typed(cfg, "batch_size", int),
        side_by_side=bool(cfg.side_by_side),
        autocast=cfg.autocast,
        log_every=_typed(cfg, "log_every", int),
        checkpoint_every=_typed(cfg, "checkpoint_every", int),
        logger=cfg.logger,
        seed=_typed(cfg, "seed", int),
        device=resolve_device(cfg.device),
        resume=bool(cfg.resume),
        progress=bool(cfg.progress),
        config=OmegaConf.to_container(cfg, resolve=True),
    )


def run_pretraining_from_config(cfg: DictConfig, *, write_summary: bool = True, phi_hooks=None) -> dict:
    """:func:`~torchrl_simmetric.pretrain.run_pretraining` on a ``configs/pretrain.yaml``
    config, in the run folder ``cfg.out_dir`` (:func:`open_run_dir`; ``resume=true`` needs a
    run there); returns the summary. The analysis of the encoders is ``recipes/pretrain.py``'s
    (``pretrain_and_analyse``), and so are the ``phi_hooks`` it hands over."""
    settings = pretrain_settings_from_config(cfg)
    return run_pretraining(
        settings,
        open_run_dir=lambda: open_run_dir(cfg, kind="pretrain", resume_needs_run=True),
        write_summary=write_summary,
        phi_hooks=phi_hooks,
    )


@dataclass(frozen=True)
class ReproduceSettings:
    """What ``recipes/reproduce.py`` runs (:func:`torchrl_simmetric.reproduce.run_reproduce`)."""

    out_dir: Path
    preset: str  # the preset the stages get, e.g. "cpu"
    env_name: str
    common: tuple[str, ...]  # overrides every stage gets: preset, device, the env group and its arguments
    seed: int  # of the pretraining run
    progress: bool
    inits: tuple[str, ...]
    seeds: tuple[int, ...]
    launcher: str  # the DQN multirun's Hydra launcher
    n_jobs: int  # parallel DQN runs (joblib only)
    pretrain_overrides: tuple[str, ...]
    dqn_overrides: tuple[str, ...]
    config_yaml: str  # the resolved config, recorded in out_dir
    pretrain_per_seed: bool = False  # a pretraining run per DQN seed (pretrain_<seed>/), not one shared


def reproduce_settings_from_config(cfg: DictConfig, preset: str) -> ReproduceSettings:
    """``configs/reproduce.yaml`` (with its preset's name) as :class:`ReproduceSettings`."""
    extra = {"dataset_epsilon": cfg.env.dataset_epsilon} if "dataset_epsilon" in cfg.env else {}
    env_overrides = [f"env={cfg.env.name}", *(f"env.{k}={v}" for k, v in {**env_kwargs(cfg.env), **extra}.items())]
    return ReproduceSettings(
        out_dir=Path(cfg.out_dir).resolve(),
        preset=preset,
        env_name=str(cfg.env.name),
        common=(f"preset={preset}", f"device={cfg.device}", *env_overrides),
        seed=_typed(cfg, "seed", int),
        progress=bool(cfg.progress),
        inits=tuple(str(i) for i in cfg.inits),
        seeds=tuple(int(s) for s in cfg.seeds),
        launcher=str(cfg.launcher),
        n_jobs=_typed(cfg, "n_jobs", int),
        pretrain_overrides=tuple(str(o) for o in cfg.pretrain_overrides),
        dqn_overrides=tuple(str(o) for o in cfg.dqn_overrides),
        config_yaml=OmegaConf.to_yaml(cfg, resolve=True),
        pretrain_per_seed=_flag(cfg, "pretrain_per_seed"),
    )
