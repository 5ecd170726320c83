"""The pretraining loop: a small, resumable training loop for the representation losses
(psi's and phi's stages; the paper's Algorithm 1 for phi).

It owns what every stage of pretraining needs and nothing else: mixed precision, one or more
optimisers each driven by its own loss term, an optional TorchRL target updater, periodic
logging through a TorchRL logger, a progress bar, and atomic checkpoints that resume with the
exact optimiser and RNG state.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import nn
from tqdm.auto import tqdm

from torchrl_simmetric.checkpoint import load_checkpoint, save_checkpoint
from torchrl_simmetric.precision import autocast_context

__all__ = ["Stage", "train_stage"]


@dataclass
class Stage:
    """One training stage.

    Attributes:
        name: used for the checkpoint file, the log prefix and the progress bar.
        loss_module: a TorchRL ``LossModule`` (its ``state_dict`` is checkpointed).
        optimizers: ``{name: optimiser}``; all step on the gradient of the sum of the loss
            module's ``loss_*`` outputs (the TorchRL convention: they sum to the objective).
            Losses whose terms touch disjoint parameters (``RecursiveMetricLoss``) can give
            each parameter group its own optimiser and learning rate this way.
        sample: returns the next training batch.
        total_steps: gradient steps of the stage.
        updater: optional TorchRL target updater (e.g. ``SoftUpdate``), stepped after the
            optimisers.
        hooks: callables ``hook(step)`` run after each step (after the updater), e.g. a
            periodic re-initialisation of a model.
        stop_when: optional ``stop_when(metrics) -> bool``, asked with each logging window's
            metrics (the means :func:`train_stage` logs); when true the stage ends there, before
            ``total_steps``, with a checkpoint of that step (e.g. psi once its inverse model is
            accurate: ``single_step.stop_accuracy``).
    """

    name: str
    loss_module: nn.Module
    optimizers: dict[str, torch.optim.Optimizer]
    sample: Callable[[], TensorDictBase]
    total_steps: int
    updater: object | None = None
    hooks: list[Callable[[int], None]] = field(default_factory=list)
    stop_when: Callable[[dict[str, float]], bool] | None = None


def _checkpoint(stage: Stage, step: int, metrics: dict, stopped: bool = False) -> dict:
    return {
        "stage": stage.name,
        "step": step,
        "stopped": stopped,
        "loss_module": stage.loss_module.state_dict(),
        "optimizers": {k: opt.state_dict() for k, opt in stage.optimizers.items()},
        "metrics": metrics,
    }


def _resume(stage: Stage, checkpoint_path: Path) -> tuple[int, dict[str, float], bool]:
    """Restore ``stage``'s loss module, optimisers and the RNG states from its checkpoint;
    returns the checkpointed step and metrics, and whether the stage had stopped there
    (``stop_when``)."""
    state = load_checkpoint(checkpoint_path)  # the RNG states are restored with it
    if state.get("stage") != stage.name:
        raise RuntimeError(
            f"{checkpoint_path} is a checkpoint of stage {state.get('stage')!r}, not "
            f"{stage.name!r}: pass resume=false or another out_dir."
        )
    if int(state["step"]) > stage.total_steps:
        raise ValueError(
            f"{checkpoint_path} holds {stage.name} trained for {int(state['step'])} steps, more than the "
            f"{stage.total_steps} asked: resume with {stage.name}.steps >= {int(state['step'])} (more steps extend "
            "a stage; fewer cannot undo them), or start a new run in another out_dir."
        )
    stage.loss_module.load_state_dict(state["loss_module"])
    for key, opt in stage.optimizers.items():
        opt.load_state_dict(state["optimizers"][key])
    return int(state["step"]), dict(state["metrics"]), bool(state.get("stopped", False))


class _LossRecord:
    """What the steps of a logging window record, kept on the device: the sums of the loss
    module's outputs, and the first step whose ``loss_*`` terms were not finite (0: none yet)
    with the terms that were not. The host reads them only when it logs or checkpoints, so a
    GPU never waits on it per step."""

    def __init__(self, device: torch.device):
        self.sums: dict[str, torch.Tensor] = {}
        self.loss_keys: list[str] = []
        self.first_bad = torch.zeros((), dtype=torch.int64, device=device)
        self.bad_terms = None
        self.count = 0
        self.started = time.perf_counter()

    def add(self, step: int, out: TensorDictBase) -> None:
        terms = torch.stack([out[key].detach().float() for key in self.loss_keys])
        bad = ~torch.isfinite(terms)
        newly = bad.any() & (self.first_bad == 0)
        self.first_bad = torch.where(newly, step, self.first_bad)
        self.bad_terms = bad if self.bad_terms is None else torch.where(newly, bad, self.bad_terms)
        for key, value in out.items():
            value = value.detach().float()
            self.sums[key] = self.sums[key] + value if key in self.sums else value
        self.count += 1

    def check_finite(self, name: str, checkpoint_path: Path, last_saved: int | None) -> None:
        """Raise ``FloatingPointError`` naming the first non-finite step and its terms, if any."""
        bad_step = int(self.first_bad)
        if not bad_step:
            return
        names = [key for key, bad in zip(self.loss_keys, self.bad_terms.tolist()) if bad]
        if last_saved is not None:
            kept = (
                f"the last good checkpoint (step {last_saved}) is kept at {checkpoint_path}. Lower the "
                "learning rate or turn autocast off; resume=true continues from it"
            )
        else:
            kept = "no checkpoint had been written yet. Lower the learning rate or turn autocast off and start again"
        raise FloatingPointError(
            f"{name}: {', '.join(names)} became NaN or inf at step {bad_step}; training stopped and {kept}."
        )

    def metrics(self) -> dict[str, float]:
        """The window's mean of each output and its steps/s; starts the next window."""
        metrics = {key: float(value) / self.count for key, value in self.sums.items()}
        metrics["steps_per_s"] = self.count / max(time.perf_counter() - self.started, 1e-9)
        self.sums, self.count, self.started = {}, 0, time.perf_counter()
        return metrics


def _gradient_step(stage: Stage, record: _LossRecord, device: torch.device, autocast: str | None) -> TensorDictBase:
    """One forward of the loss module on the next batch, one backward of the sum of its
    ``loss_*`` terms, then a step of each optimiser; returns the loss module's outputs."""
    batch = stage.sample()
    with autocast_context(device, autocast):
        out = stage.loss_module(batch)
    for opt in stage.optimizers.values():
        opt.zero_grad(set_to_none=True)
    if not record.loss_keys:
        record.loss_keys = [key for key in out.keys() if key.startswith("loss_")]
    total = sum(out[key] for key in record.loss_keys)
    total.backward()
    for opt in stage.optimizers.values():
        opt.step()
    return out


def _log(logger, stage: Stage, metrics: dict[str, float], step: int, bar) -> None:
    if logger is not None:
        for key, value in metrics.items():
            logger.log_scalar(f"{stage.name}/{key}", value, step=step)
    bar.set_postfix({k: f"{v:.4g}" for k, v in metrics.items() if k != "steps_per_s"})


def train_stage(
    stage: Stage,
    *,
    device: torch.device,
    checkpoint_path: str | os.PathLike,
    logger=None,
    log_every: int = 50,
    checkpoint_every: int = 500,
    autocast: str | None = None,
    resume: bool = False,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
) -> dict:
    """Run ``stage`` to ``total_steps``; returns the last logged metrics and timings.

    For the multi-step stage (:func:`torchrl_simmetric.pretrain.multi_step_stage`) this loop
    is the paper's Algorithm 1, one iteration per step:

    1. for t = 1 .. ``total_steps``:
    2. sample a batch B from the dataset (``stage.sample()``);
    3. train the forward model P_hat in the latent space of phi_bar with an MSE loss
       (``loss_forward``: its gradient reaches P only);
    4. train the representation on all pairs of B, eq. 3 (``loss_metric``, towards d_hat of
       eq. 4): steps 3 and 4 share one forward pass of the loss module and one backward of
       the summed ``loss_*`` terms, then each optimiser steps;
    5. update the target parameters, theta_bar <- tau theta + (1 - tau) theta_bar
       (``stage.updater``, a TorchRL soft update);
    6. end for (hooks such as ``multi_step.reset_model_every`` run after step 5).

    The single-step stage runs the same loop with eq. 5 and no target.

    A ``stage.stop_when`` that holds for a logging window's metrics ends the stage at that step
    (checkpointed, and ``"stopped_early": True`` in the returned record); a resumed stage that
    had stopped trains no further.

    With ``resume`` and an existing checkpoint, the loss module, optimisers and RNG state are
    restored and training continues from the checkpointed step, so an interrupted run and an
    uninterrupted one take the same gradient steps. ``on_checkpoint(step)`` runs after each
    checkpoint is written (the recipe records the step in its run folder's marker).

    A loss term that becomes NaN or inf stops the stage with a ``FloatingPointError`` naming the
    first such step and term; it is noticed at the next logging or checkpoint step (the
    losses are only read back from the device then), and no checkpoint is written after it.
    """
    checkpoint_path = Path(checkpoint_path)
    start_step, metrics, stopped = (
        _resume(stage, checkpoint_path) if resume and checkpoint_path.exists() else (0, {}, False)
    )
    if stopped:  # it ended there on its stop condition: nothing left to train
        return {"steps": start_step, **metrics, "stopped_early": True}
    bar = tqdm(
        total=stage.total_steps,
        initial=start_step,
        desc=stage.name,
        unit="step",
        disable=not progress,
        dynamic_ncols=True,
    )
    record = _LossRecord(device)
    last_saved = start_step or None  # the step of the checkpoint on disk, if this run has one
    step = start_step
    try:
        for step in range(start_step + 1, stage.total_steps + 1):  # 1.
            out = _gradient_step(stage, record, device, autocast)  # 2.-4.
            if stage.updater is not None:  # 5.
                stage.updater.step()
            for hook in stage.hooks:  # 6.
                hook(step)
            record.add(step, out)
            if (log_every > 0 and step % log_every == 0) or step == stage.total_steps:
                record.check_finite(stage.name, checkpoint_path, last_saved)
                metrics = record.metrics()
                _log(logger, stage, metrics, step, bar)
                stopped = stage.stop_when is not None and bool(stage.stop_when(metrics))
            if stopped or (checkpoint_every > 0 and step % checkpoint_every == 0) or step == stage.total_steps:
                record.check_finite(stage.name, checkpoint_path, last_saved)  # only finite losses are saved
                save_checkpoint(checkpoint_path, _checkpoint(stage, step, metrics, stopped))
                last_saved = step
                if on_checkpoint is not None:
                    on_checkpoint(step)
            bar.update(1)
            if stopped:
                break
    finally:
        bar.close()
    return {"steps": step, **metrics, **({"stopped_early": True} if stopped else {})}
