"""Pretraining of the single-step encoder psi and the multi-step encoder phi (paper Sec. 4,
appendix A.2), and loading the trained encoders back."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torchrl.record.loggers import get_logger

from torchrl_simmetric.config import collect_from_config, open_run_dir, resolve_device
from torchrl_simmetric.data import load_dataset, load_dataset_meta, make_dataset_env
from torchrl_simmetric.modules import CoordConvEncoder, ForwardModel, GaussianForwardModel, InverseDynamicsHead
from torchrl_simmetric.modules.io import ENCODER_KINDS, build_encoder, load_encoder, save_encoder
from torchrl_simmetric.objectives import TARGETS, FusedSoftUpdate, InverseDynamicsLoss, RecursiveMetricLoss
from torchrl_simmetric.training import Stage, resolve_autocast, train_stage
from torchrl_simmetric.utils import atomic_write_json

__all__ = [
    "ENCODER_KINDS",
    "build_encoder",
    "load_encoder",
    "multi_step_data",
    "multi_step_stage",
    "run_pretraining",
    "save_encoder",
    "single_step_stage",
]


def _make_logger(cfg: DictConfig, run_dir: Path):
    if cfg.logger in (None, "none", ""):
        return None
    if cfg.logger == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ImportError("logger=tensorboard needs the tensorboard package: pip install tensorboard") from None
    if cfg.logger not in ("csv", "tensorboard"):
        raise ValueError(f"logger must be csv, tensorboard or none, got {cfg.logger!r}.")
    return get_logger(cfg.logger, logger_name=str(run_dir / "logs"), experiment_name="pretrain")


def _dataset(cfg: DictConfig, run_dir: Path, device) -> Path:
    """The dataset folder: ``cfg.dataset``, or one collected into the run folder."""
    if cfg.dataset:
        path = Path(cfg.dataset)
        meta = load_dataset_meta(path)  # fails early, with the fix, on a bad folder
        if meta["env"]["name"] != cfg.env.name:
            raise ValueError(
                f"the dataset at {path} holds {meta['env']['name']} transitions but env={cfg.env.name}: pass "
                f"env={meta['env']['name']} (the encoder config follows the env), or a {cfg.env.name} dataset."
            )
        return path
    if cfg.single_step.from_run and (Path(cfg.single_step.from_run) / "dataset" / "meta.json").exists():
        return Path(cfg.single_step.from_run) / "dataset"  # the data psi was trained on
    path = run_dir / "dataset"
    if not (path / "meta.json").exists():
        collect_from_config(cfg, path, overwrite=True, device=device)
    return path


def single_step_stage(cfg: DictConfig, psi: CoordConvEncoder, num_actions: int, sample) -> Stage:
    """The single-step stage of ``cfg`` (inverse dynamics, eq. 5) training ``psi``."""
    ss = cfg.single_step
    device = next(psi.parameters()).device
    head = InverseDynamicsHead(psi.latent_dim, num_actions).to(device)
    forward = ForwardModel(psi.latent_dim, num_actions).to(device) if float(ss.forward_coef) > 0 else None
    loss = InverseDynamicsLoss(psi, head, forward_model=forward, forward_coef=float(ss.forward_coef))
    return Stage(
        "single_step", loss, {"adam": torch.optim.Adam(loss.parameters(), lr=float(ss.lr))}, sample, int(ss.steps)
    )


def multi_step_data(cfg: DictConfig) -> dict[str, Any]:
    """What the multi-step stage's batches must carry for ``cfg.multi_step.targets`` and
    ``partners``: keyword arguments of :func:`~torchrl_simmetric.data.load_dataset`."""
    ms = cfg.multi_step
    return {
        "successors": ms.targets == "successors",
        "walk_steps": int(ms.walk_steps) if ms.targets == "coupled_walk" else 0,
        "walk_groups": int(ms.walk_groups),
        "partners": tuple(_partners(ms)),
    }


def _partners(ms: DictConfig) -> dict[str, float]:
    """The extra pair terms switched on (weight > 0) in ``multi_step.partners``."""
    return {name: float(weight) for name, weight in (ms.partners or {}).items() if float(weight) > 0}


def multi_step_stage(cfg: DictConfig, phi: CoordConvEncoder, psi: nn.Module, num_actions: int, sample) -> Stage:
    """The multi-step stage of ``cfg`` (the recursive metric, eqs. 2-4 and Algorithm 1)
    training ``phi`` on the frozen base encoder ``psi``; ``sample`` draws batches that carry
    what :func:`multi_step_data` asks for."""
    ms = cfg.multi_step
    device = next(phi.parameters()).device
    forward_model = None
    if ms.targets == "latent_model":
        model_class = GaussianForwardModel if ms.transition == "gaussian" else ForwardModel
        forward_model = model_class(phi.latent_dim, num_actions).to(device)
    loss = RecursiveMetricLoss(
        phi,
        forward_model,
        base_encoder=psi,
        num_actions=num_actions,
        gamma=float(ms.gamma),
        targets=ms.targets,
        action_reduction=ms.action_reduction,
        pairs=ms.pairs,
        distance_loss=ms.distance_loss,
        relative_floor=float(ms.relative_floor),
        transition=ms.transition,
        base_scale=ms.base_scale,
        partners=_partners(ms),
        partner_rows=ms.get("partner_rows"),
    )
    optimizers = {"encoder": torch.optim.Adam(loss.encoder_network_params.values(True, True), lr=float(ms.lr))}
    hooks = []
    if forward_model is not None:
        optimizers["forward_model"] = torch.optim.Adam(forward_model.parameters(), lr=float(ms.lr))
        if ms.reset_model_every:
            hooks.append(_model_reset(forward_model, optimizers["forward_model"], int(ms.reset_model_every)))
    return Stage(
        "multi_step",
        loss,
        optimizers,
        sample,
        int(ms.steps),
        updater=FusedSoftUpdate(loss, tau=float(ms.tau)),
        hooks=hooks,
    )


@torch.no_grad()
def init_from_base(phi: CoordConvEncoder, psi: CoordConvEncoder, observation: torch.Tensor) -> float:
    """Start phi as psi scaled so that its mean l1 distance over ``observation`` (a batch) is 1,
    i.e. phi's distances are C / mean(C), the first term of eq. 2 under
    ``base_scale=batch_mean`` (``multi_step.init=psi``); returns the factor. Both encoders must
    have the same architecture."""
    if phi.config != psi.config:
        raise ValueError(
            "multi_step.init=psi copies psi's weights into phi, so both need the same encoder settings; got "
            f"phi {phi.config} and psi {psi.config} (e.g. a single_step.from_run psi built differently): "
            "use multi_step.init=fresh or the same encoder settings."
        )
    phi.load_state_dict(psi.state_dict())
    return scale_to_mean_distance(phi, observation, 1.0)


#: multi_step.init: how phi starts (see configs/pretrain.yaml).
PHI_INITS = ("fresh", "torch", "psi", "small")

#: multi_step.init=small: phi's fresh mean l1 distance, in units of the target's mean (~1).
SMALL_START = 0.01


@torch.no_grad()
def scale_to_mean_distance(encoder: CoordConvEncoder, observation: torch.Tensor, mean: float) -> float:
    """Scale ``encoder``'s latent exactly so that its mean l1 distance over ``observation`` (a
    batch) is ``mean``; returns the factor."""
    z = encoder(observation).float()
    current = torch.cdist(z, z, p=1).mean().item()
    if not current > 0:
        raise ValueError("the encoder's latents do not vary over the batch: there is no distance to scale.")
    encoder.scale_output_(mean / current)
    return mean / current


def _model_reset(model: nn.Module, optimizer: torch.optim.Optimizer, every: int):
    """A stage hook that re-initialises the forward model P (and forgets its Adam moments)
    every ``every`` steps (``multi_step.reset_model_every``)."""
    if every < 1:
        raise ValueError(f"multi_step.reset_model_every must be >= 1 or null, got {every}.")

    def hook(step: int) -> None:
        if step % every == 0:
            for module in model.modules():
                if hasattr(module, "reset_parameters"):
                    module.reset_parameters()
            optimizer.state.clear()

    return hook


def _check_settings(cfg: DictConfig) -> None:
    """Refuse settings that cannot train, before any data is collected."""
    ms = cfg.multi_step
    if not 0.0 < float(ms.gamma) < 1.0:
        raise ValueError(f"multi_step.gamma must lie in (0, 1), got {ms.gamma} (the paper uses 0.75).")
    if not 0.0 < float(ms.tau) <= 1.0:
        raise ValueError(f"multi_step.tau must lie in (0, 1], got {ms.tau} (the paper uses 0.005).")
    if ms.get("init", "fresh") not in PHI_INITS:
        raise ValueError(f"multi_step.init must be one of {', '.join(PHI_INITS)}, got {ms.init!r}.")
    if ms.targets not in TARGETS:  # the loss checks it too, but only after psi has trained
        raise ValueError(f"multi_step.targets must be one of {list(TARGETS)}, got {ms.targets!r}.")
    for name in ("single_step", "multi_step"):
        if int(cfg[name].steps) < 1 or not float(cfg[name].lr) > 0:
            raise ValueError(f"{name}.steps must be >= 1 and {name}.lr > 0, got {cfg[name].steps} and {cfg[name].lr}.")


def run_pretraining(cfg: DictConfig) -> dict[str, Any]:
    """The whole of ``recipes/pretrain.py``: data, psi, phi, analysis, summary.

    Returns the summary written to ``out_dir/summary.json``.
    """
    started = time.perf_counter()
    device = resolve_device(cfg.device)
    autocast, autocast_reason = resolve_autocast(cfg.autocast, device)  # an unknown name fails here
    print(f"autocast={cfg.autocast} -> {autocast} ({autocast_reason})", flush=True)
    _check_settings(cfg)
    run_dir = open_run_dir(cfg, resume_needs_run=True)
    torch.manual_seed(int(cfg.seed))

    # 1. Offline data (collected first when no dataset is given).
    dataset_dir = _dataset(cfg, run_dir, device)
    rb = load_dataset(dataset_dir, batch_size=int(cfg.batch_size), device=device)
    env = make_dataset_env(dataset_dir)
    env_record = {"name": rb.meta["env"]["name"], "kwargs": rb.meta["env"]["kwargs"]}
    observation_shape = tuple(env.observation_spec["observation"].shape[-3:])
    num_actions = int(env.action_spec.space.n)
    logger = _make_logger(cfg, run_dir)
    common = dict(
        device=device,
        logger=logger,
        log_every=int(cfg.log_every),
        checkpoint_every=int(cfg.checkpoint_every),
        autocast=autocast,
        resume=bool(cfg.resume),
        progress=bool(cfg.progress),
    )
    summary: dict[str, Any] = {
        "dataset": str(dataset_dir),
        "env": env_record,
        "device": str(device),
        "autocast": {"requested": cfg.autocast, "used": autocast, "reason": autocast_reason},
    }

    # 2. Single-step encoder psi: inverse dynamics (eq. 5).
    ss = cfg.single_step
    psi = build_encoder(observation_shape, cfg.encoder).to(device)
    psi_path = run_dir / "single_step_encoder.pt"
    if ss.from_run:  # reuse a finished run's psi: only phi is trained here
        source = load_encoder(ss.from_run, "single_step")
        if source.env != env_record:
            raise ValueError(
                f"single_step.from_run={ss.from_run} holds a psi trained on {source.env}, but this run's data is "
                f"{env_record}: pass that run's dataset (dataset=...) and env settings, or train psi here."
            )
        psi = source.to(device)  # as it was built there (phi's encoder settings may differ)
        save_encoder(psi, psi_path, kind="single_step", env=env_record)
        previous = Path(ss.from_run) / "single_step_summary.json"
        summary["single_step"] = {
            "from_run": str(ss.from_run),
            **(json.loads(previous.read_text()) if previous.exists() else {}),
        }
    elif cfg.resume and psi_path.exists():
        psi.load_state_dict(load_encoder(psi_path, "single_step").state_dict())
        summary["single_step"] = json.loads((run_dir / "single_step_summary.json").read_text())
    else:
        stage = single_step_stage(cfg, psi, num_actions, rb.sample)
        summary["single_step"] = train_stage(
            stage, checkpoint_path=run_dir / "checkpoints" / "single_step.pt", **common
        )
        save_encoder(psi, psi_path, kind="single_step", env=env_record)
        atomic_write_json(run_dir / "single_step_summary.json", summary["single_step"])

    # 3. Multi-step encoder phi: recursive metric on the frozen psi (eqs. 2-4, Algorithm 1).
    psi.eval().requires_grad_(False)
    phi = build_encoder(observation_shape, cfg.encoder, init="torch" if cfg.multi_step.init == "torch" else None)
    phi = phi.to(device)
    extras = multi_step_data(cfg)  # the paper's targets need nothing beyond psi's batches
    needs_more = extras["successors"] or extras["walk_steps"] or extras["partners"]
    rb_phi = load_dataset(dataset_dir, batch_size=int(cfg.batch_size), device=device, **extras) if needs_more else rb
    if cfg.multi_step.init == "psi":
        init_from_base(phi, psi, rb.sample()["observation"])
    elif cfg.multi_step.init == "small":
        scale_to_mean_distance(phi, rb.sample()["observation"], SMALL_START)
    stage = multi_step_stage(cfg, phi, psi, num_actions, rb_phi.sample)
    summary["multi_step"] = train_stage(stage, checkpoint_path=run_dir / "checkpoints" / "multi_step.pt", **common)
    save_encoder(phi, run_dir / "multi_step_encoder.pt", kind="multi_step", env=env_record)

    # 4. What the representations attend to (paper Sec. 5.4).
    if cfg.analysis.enabled:
        from torchrl_simmetric.analysis.report import analyse_run

        summary["analysis"] = analyse_run(run_dir, cfg.analysis, device=device, progress=True)

    summary["wall_s"] = round(time.perf_counter() - started, 1)
    summary["config"] = OmegaConf.to_container(cfg, resolve=True)
    atomic_write_json(run_dir / "summary.json", summary)
    return summary
