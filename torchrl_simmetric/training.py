"""A small, resumable training loop for the representation losses.

It owns what every stage of pretraining needs and nothing else: mixed precision, one or more
optimisers each driven by its own loss term, an optional TorchRL target updater, periodic
logging through a TorchRL logger, a progress bar, and atomic checkpoints that resume with the
exact optimiser and RNG state.
"""
from __future__ import annotations

import os
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDictBase
from torch import nn
from tqdm.auto import tqdm

from torchrl_simmetric.utils import atomic_save

__all__ = ["Stage", "autocast_context", "train_stage"]


def autocast_context(device: torch.device, dtype: str | None):
    """``torch.autocast`` for ``dtype`` in {"bf16", "fp16"}; a no-op for None / "none"."""
    if dtype in (None, "none", "fp32"):
        return nullcontext()
    dtypes = {"bf16": torch.bfloat16, "fp16": torch.float16}
    if dtype not in dtypes:
        raise ValueError(f"autocast must be one of none, bf16, fp16; got {dtype!r}.")
    return torch.autocast(device.type, dtype=dtypes[dtype])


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
    """

    name: str
    loss_module: nn.Module
    optimizers: dict[str, torch.optim.Optimizer]
    sample: Callable[[], TensorDictBase]
    total_steps: int
    updater: object | None = None


def _checkpoint(stage: Stage, step: int, metrics: dict) -> dict:
    return {
        "stage": stage.name,
        "step": step,
        "loss_module": stage.loss_module.state_dict(),
        "optimizers": {k: opt.state_dict() for k, opt in stage.optimizers.items()},
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "metrics": metrics,
    }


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
) -> dict:
    """Run ``stage`` to ``total_steps``; returns the last logged metrics and timings.

    With ``resume`` and an existing checkpoint, the loss module, optimisers and RNG state are
    restored and training continues from the checkpointed step, so an interrupted run and an
    uninterrupted one take the same gradient steps.

    A loss term that becomes NaN or inf stops the stage with a ``FloatingPointError`` naming the
    first such step and term; it is noticed at the next logging or checkpoint step (the
    losses are only read back from the device then), and no checkpoint is written after it.
    """
    checkpoint_path = Path(checkpoint_path)
    start_step = 0
    metrics: dict[str, float] = {}
    if resume and checkpoint_path.exists():
        # On the CPU: the RNG states must stay CPU tensors; load_state_dict moves the rest.
        state = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        if state.get("stage") != stage.name:
            raise RuntimeError(
                f"{checkpoint_path} is a checkpoint of stage {state.get('stage')!r}, not "
                f"{stage.name!r}: pass resume=false or another out_dir."
            )
        stage.loss_module.load_state_dict(state["loss_module"])
        for key, opt in stage.optimizers.items():
            opt.load_state_dict(state["optimizers"][key])
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        start_step, metrics = int(state["step"]), dict(state["metrics"])

    bar = tqdm(
        total=stage.total_steps, initial=start_step, desc=stage.name, unit="step",
        disable=not progress, dynamic_ncols=True,
    )
    # Everything a step records stays on the device: the sums of the outputs, and the first
    # step whose loss terms were not finite (0: none yet) with the terms that were not. The
    # host reads them only when it logs or checkpoints, so a GPU never waits on it per step.
    sums: dict[str, torch.Tensor] = {}
    loss_keys: list[str] = []
    first_bad = torch.zeros((), dtype=torch.int64, device=device)
    bad_terms = None
    last_saved = start_step or None  # the step of the checkpoint on disk, if this run has one
    count = 0
    started = time.perf_counter()
    step = start_step

    def check_finite() -> None:
        bad_step = int(first_bad)
        if bad_step:
            names = [key for key, bad in zip(loss_keys, bad_terms.tolist()) if bad]
            if last_saved is not None:
                kept = (f"the last good checkpoint (step {last_saved}) is kept at {checkpoint_path}. Lower the "
                        "learning rate or turn autocast off; resume=true continues from it")
            else:
                kept = "no checkpoint had been written yet. Lower the learning rate or turn autocast off and start again"
            raise FloatingPointError(
                f"{stage.name}: {', '.join(names)} became NaN or inf at step {bad_step}; training stopped and {kept}."
            )

    try:
        for step in range(start_step + 1, stage.total_steps + 1):
            batch = stage.sample()
            with autocast_context(device, autocast):
                out = stage.loss_module(batch)
            for opt in stage.optimizers.values():
                opt.zero_grad(set_to_none=True)
            if not loss_keys:
                loss_keys = [key for key in out.keys() if key.startswith("loss_")]
            total = sum(out[key] for key in loss_keys)
            total.backward()
            for opt in stage.optimizers.values():
                opt.step()
            if stage.updater is not None:
                stage.updater.step()
            terms = torch.stack([out[key].detach().float() for key in loss_keys])
            bad = ~torch.isfinite(terms)
            newly = bad.any() & (first_bad == 0)
            first_bad = torch.where(newly, step, first_bad)
            bad_terms = bad if bad_terms is None else torch.where(newly, bad, bad_terms)
            for key, value in out.items():
                value = value.detach().float()
                sums[key] = sums[key] + value if key in sums else value
            count += 1
            if step % log_every == 0 or step == stage.total_steps:
                check_finite()
                metrics = {key: float(value) / count for key, value in sums.items()}
                metrics["steps_per_s"] = count / max(time.perf_counter() - started, 1e-9)
                if logger is not None:
                    for key, value in metrics.items():
                        logger.log_scalar(f"{stage.name}/{key}", value, step=step)
                bar.set_postfix({k: f"{v:.4g}" for k, v in metrics.items() if k != "steps_per_s"})
                sums, count, started = {}, 0, time.perf_counter()
            if step % checkpoint_every == 0 or step == stage.total_steps:
                check_finite()  # a checkpoint is only ever written from finite losses
                atomic_save(_checkpoint(stage, step, metrics), checkpoint_path)
                last_saved = step
            bar.update(1)
    finally:
        bar.close()
    return {"steps": step, **metrics}
