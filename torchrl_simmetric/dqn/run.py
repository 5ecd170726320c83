"""``recipes/dqn_her.py`` in the package: the Q-network's encoder (fresh, or psi / phi from a
pretraining run), training, logs, ``summary.json`` and ``history.json``."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torchrl.record.loggers import get_logger

from torchrl_simmetric.dqn.loop import make_dqn, make_env, train_loop
from torchrl_simmetric.dqn.model import rescale_latent
from torchrl_simmetric.dqn.settings import DQNSettings
from torchrl_simmetric.folders import record_progress, stamp_summary
from torchrl_simmetric.modules.io import DATA_INIT_STATES, ENCODER_KINDS, build_encoder, data_init_, load_encoder
from torchrl_simmetric.precision import resolve_autocast
from torchrl_simmetric.utils import atomic_write_json, atomic_write_text

__all__ = ["DQNRun", "make_encoder", "run_dqn_her"]

#: The worlds ``latent_scale=unit`` measures the latents on are seeded ``seed + this``.
LATENT_SCALE_SEED_OFFSET = 20_000
#: ... and those a fresh encoder's ``encoder.data_init`` sees, ``seed + this``.
DATA_INIT_SEED_OFFSET = 30_000
#: ``latent_scale`` values: as built or trained (``none``, the paper); every encoder's latents
#: scaled by one factor to std 1 (``unit``); ``unit`` for pretrained encoders only (``pretrained``).
LATENT_SCALES = (None, "none", "unit", "pretrained")


@dataclass(kw_only=True)
class DQNRun:
    """What a run of ``recipes/dqn_her.py`` adds around the training loop (its defaults are the
    recipe's, :func:`torchrl_simmetric.schema.dqn_her_schema`)."""

    init: str = "none"  # none | single_step (psi) | multi_step (phi): the Q-network's encoder
    encoder_path: str | None = None  # out_dir of recipes/pretrain.py (needed unless init=none)
    encoder: Mapping = field(default_factory=dict)  # init=none: the architecture (configs/encoder/<env>.yaml)
    finetune: bool = True  # whether the encoder trains with the Q head
    # pretrained (the recipe's default): unit for a pretrained encoder (init=single_step / multi_step),
    # none for a fresh one | unit: every encoder's latents scaled by one factor to std 1 | none (paper)
    latent_scale: str | None = "pretrained"
    logger: str | None = "csv"  # csv | tensorboard | none
    progress: bool = True  # print each evaluation's row
    resume: bool = False  # continue from the run folder's checkpoint.pt
    config: dict | None = None  # recorded in summary.json as "config" (the recipe's resolved config)


def _check(run: DQNRun) -> None:
    if run.init not in ("none", *ENCODER_KINDS):
        raise ValueError(f"init must be none, single_step, multi_step or autoencoder, got {run.init!r}.")
    if run.init != "none" and not run.encoder_path:
        raise ValueError(
            f"init={run.init} needs encoder_path=RUN_DIR, the out_dir of a `python recipes/pretrain.py` run."
        )
    if run.latent_scale not in LATENT_SCALES:
        raise ValueError(
            f"latent_scale must be one of {', '.join(map(str, LATENT_SCALES[1:]))}, got {run.latent_scale!r}."
        )


def _reset_states(settings: DQNSettings, seed_offset: int, num: int) -> torch.Tensor:
    """The observations of ``num`` fresh worlds of the run's env, seeded ``seed + seed_offset``."""
    return make_env(settings, seed=int(settings.seed) + seed_offset, num_envs=num).reset()["observation"]


def make_encoder(settings: DQNSettings, run: DQNRun) -> tuple[nn.Module, float | None]:
    """The Q-network's encoder for ``settings``' env, built or loaded as ``run`` says, and the
    factor ``latent_scale`` scaled it by (None: not scaled). A fresh encoder's weights are drawn
    from torch's generator seeded with ``settings.seed``, so that a run repeats from its seed."""
    observation_shape = tuple(make_env(settings, seed=0).observation_spec["observation"].shape[-3:])
    if run.init == "none":
        torch.manual_seed(int(settings.seed))
        encoder = build_encoder(observation_shape, run.encoder)
        data_init_(encoder, run.encoder, lambda: _reset_states(settings, DATA_INIT_SEED_OFFSET, DATA_INIT_STATES))
    else:
        encoder = load_encoder(run.encoder_path, run.init)
        if tuple(encoder.observation_shape) != observation_shape:
            raise ValueError(
                f"the {run.init} encoder at {run.encoder_path} was trained on observations of shape "
                f"{tuple(encoder.observation_shape)} (env {encoder.env}), but this env gives "
                f"{observation_shape}: pretrain on this env, or set env.* to match the encoder."
            )
        encoder.train()
    latent_factor = None
    if run.latent_scale == "unit" or (run.latent_scale == "pretrained" and run.init != "none"):
        latent_factor = rescale_latent(encoder, _reset_states(settings, LATENT_SCALE_SEED_OFFSET, 256))
    if not run.finetune:
        encoder.requires_grad_(False)
    return encoder, latent_factor


def _make_log(run: DQNRun, run_dir: Path, frames_per_batch: int) -> Callable[[dict], None]:
    """Each evaluation's row to the TorchRL logger ``run.logger`` (under ``run_dir/logs``) and,
    with ``run.progress``, to stdout; the steps its checkpoint holds (saved just before each
    evaluation's row) to the folder's marker (:func:`~torchrl_simmetric.folders.record_progress`)."""
    logger = (
        None
        if run.logger in (None, "none", "")
        else get_logger(run.logger, logger_name=str(run_dir / "logs"), experiment_name="dqn_her")
    )

    def log(row: dict) -> None:
        if logger is not None:
            for key, value in row.items():
                if key != "env_steps":
                    logger.log_scalar(key, value, step=row["env_steps"])
        if run.progress:
            print(", ".join(f"{k} {v:.4g}" for k, v in row.items()), flush=True)
        # a run ends on the batch that passes total_steps: any total_steps above steps - batch gives this run
        record_progress(run_dir, "total_steps", max(1, int(row["env_steps"]) - frames_per_batch + 1))

    return log


def run_dqn_her(settings: DQNSettings, run: DQNRun, *, open_run_dir: Callable[[], Path]) -> dict:
    """The whole of ``recipes/dqn_her.py``: build the Q-network's encoder and the loop's parts,
    train, log, write ``summary.json`` and ``history.json``; returns the summary.

    Every input is checked before any training, and before ``open_run_dir`` is called: it
    creates and returns the run folder (:func:`torchrl_simmetric.config.open_run_dir`), so bad
    input leaves no folder behind. The checkpoint is the folder's ``checkpoint.pt``.
    """
    # 1. Inputs, checked by the parts that use them, before any training.
    _check(run)
    encoder, latent_factor = make_encoder(settings, run)
    parts = make_dqn(encoder, settings)  # the env, the HER strategy, autocast
    autocast, autocast_reason = resolve_autocast(settings.autocast, settings.device)
    print(f"autocast={settings.autocast} -> {autocast} ({autocast_reason})", flush=True)
    run_dir = open_run_dir()

    # 2. Train.
    out = train_loop(
        parts,
        settings,
        log=_make_log(run, run_dir, settings.num_envs * settings.steps_per_batch),
        checkpoint_path=run_dir / "checkpoint.pt",
        resume=run.resume,
    )

    # 3. Summary.
    summary = {k: v for k, v in out.items() if k != "history"}
    summary.update(
        init=run.init,
        encoder_path=run.encoder_path,
        finetune=bool(run.finetune),
        seed=int(settings.seed),
        latent_factor=latent_factor,
    )
    summary["autocast"] = {"requested": settings.autocast, "used": autocast, "reason": autocast_reason}
    summary["config"] = run.config
    atomic_write_text(run_dir / "history.json", json.dumps(out["history"], indent=2))
    summary = stamp_summary(run_dir, summary)
    atomic_write_json(run_dir / "summary.json", summary)  # last: the run is finished
    return summary
