"""The two training stages of pretraining (paper Sec. 4), each a
:class:`~torchrl_simmetric.pretrain.loop.Stage` for :func:`~torchrl_simmetric.pretrain.loop.train_stage`."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_simmetric.modules import ForwardModel, GaussianForwardModel, InverseDynamicsHead, PixelDecoder
from torchrl_simmetric.objectives import FusedSoftUpdate, InverseDynamicsLoss, ReconstructionLoss, RecursiveMetricLoss
from torchrl_simmetric.pretrain.loop import Stage
from torchrl_simmetric.pretrain.settings import AutoencoderSettings, MultiStepSettings, SingleStepSettings

__all__ = [
    "SideBySideLoss",
    "autoencoder_stage",
    "check_multi_step",
    "multi_step_data",
    "multi_step_stage",
    "side_by_side_stage",
    "single_step_stage",
]


def single_step_stage(settings: SingleStepSettings, psi: nn.Module, num_actions: int, sample) -> Stage:
    """The single-step stage (inverse dynamics, eq. 5) training ``psi``."""
    device = next(psi.parameters()).device
    head = InverseDynamicsHead(psi.latent_dim, num_actions, inputs=settings.head_inputs).to(device)
    coef = float(settings.forward_coef)
    forward = ForwardModel(psi.latent_dim, num_actions).to(device) if coef > 0 else None
    loss = InverseDynamicsLoss(psi, head, forward_model=forward, forward_coef=coef)
    optimizers = {"adam": torch.optim.Adam(loss.parameters(), lr=float(settings.lr))}
    stop_when = None
    if settings.stop_accuracy is not None:
        threshold = float(settings.stop_accuracy)
        stop_when = lambda metrics: metrics.get("accuracy", 0.0) >= threshold  # noqa: E731
    return Stage("single_step", loss, optimizers, sample, int(settings.steps), stop_when=stop_when)


def autoencoder_stage(settings: AutoencoderSettings, encoder: nn.Module, sample) -> Stage:
    """The reconstruction baseline's stage: ``encoder`` and a :class:`PixelDecoder` trained on
    pixel MSE (:class:`ReconstructionLoss`)."""
    device = next(encoder.parameters()).device
    decoder = PixelDecoder(encoder.latent_dim, encoder.observation_shape).to(device)
    loss = ReconstructionLoss(encoder, decoder)
    optimizers = {"adam": torch.optim.Adam(loss.parameters(), lr=float(settings.lr))}
    return Stage("autoencoder", loss, optimizers, sample, int(settings.steps))


def multi_step_data(settings: MultiStepSettings) -> dict[str, Any]:
    """What the multi-step stage's batches must carry for ``settings.targets`` and
    ``partners``: keyword arguments of :func:`~torchrl_simmetric.data.load_dataset`."""
    return {
        "successors": settings.targets == "successors",
        "walk_steps": int(settings.walk_steps) if settings.targets == "coupled_walk" else 0,
        "walk_groups": int(settings.walk_groups),
        "partners": tuple(_partners(settings)),
    }


def _partners(settings: MultiStepSettings) -> dict[str, float]:
    """The extra pair terms switched on (weight > 0) in ``partners``."""
    return {name: float(weight) for name, weight in (settings.partners or {}).items() if float(weight) > 0}


def multi_step_stage(settings: MultiStepSettings, phi: nn.Module, psi: nn.Module, num_actions: int, sample) -> Stage:
    """The multi-step stage (the recursive metric, eqs. 2-4 and Algorithm 1) training ``phi``
    on the frozen base encoder ``psi``; ``sample`` draws batches that carry what
    :func:`multi_step_data` asks for."""
    ms = settings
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
        partner_rows=ms.partner_rows,
        partner_loss=ms.partner_loss,
    )
    optimizers = {"encoder": torch.optim.Adam(loss.encoder_network_params.values(True, True), lr=float(ms.lr))}
    hooks = []
    if forward_model is not None:
        optimizers["forward_model"] = torch.optim.Adam(forward_model.parameters(), lr=float(ms.lr))
        if ms.reset_model_every:
            hooks.append(_model_reset(forward_model, optimizers["forward_model"], int(ms.reset_model_every)))
    updater = FusedSoftUpdate(loss, tau=float(ms.tau))
    return Stage("multi_step", loss, optimizers, sample, int(ms.steps), updater=updater, hooks=hooks)


class SideBySideLoss(nn.Module):
    """psi's and phi's losses on one batch, as the released code trains them: phi's base
    distance C comes from the psi being trained (read without gradient, before this step's
    update), not from a frozen one.

    Outputs: psi's ``loss_inverse`` and ``accuracy``, its forward term as ``loss_psi_forward``
    (phi's own forward model keeps ``loss_forward``), then phi's outputs. Each term's gradient
    reaches only its own networks, so one backward of their sum trains both.
    """

    def __init__(self, single_step: nn.Module, multi_step: nn.Module):
        super().__init__()
        self.single_step, self.multi_step = single_step, multi_step

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        psi_out = self.single_step(tensordict)
        out = {("loss_psi_forward" if key == "loss_forward" else key): value for key, value in psi_out.items()}
        out.update(self.multi_step(tensordict).items())
        return TensorDict(out, batch_size=[])


def side_by_side_stage(psi_stage: Stage, phi_stage: Stage) -> Stage:
    """One stage training psi and phi together (``side_by_side=true``, the released code) for
    ``phi_stage.total_steps`` steps on ``phi_stage``'s batches; each keeps its optimisers, phi its
    target updater and hooks. psi's step budget and early stop do not apply."""
    optimizers = {f"single_step.{k}": v for k, v in psi_stage.optimizers.items()}
    optimizers.update({f"multi_step.{k}": v for k, v in phi_stage.optimizers.items()})
    loss = SideBySideLoss(psi_stage.loss_module, phi_stage.loss_module)
    return Stage(
        "side_by_side",
        loss,
        optimizers,
        phi_stage.sample,
        phi_stage.total_steps,
        updater=phi_stage.updater,
        hooks=phi_stage.hooks,
    )


def _model_reset(model: nn.Module, optimizer: torch.optim.Optimizer, every: int):
    """A stage hook that re-initialises the forward model P (and forgets its Adam moments)
    every ``every`` steps (``multi_step.reset_model_every``)."""
    if every < 1:
        raise ValueError(f"reset_model_every must be >= 1, or 0 / null (never), got {every}.")

    def hook(step: int) -> None:
        if step % every == 0:
            for module in model.modules():
                if hasattr(module, "reset_parameters"):
                    module.reset_parameters()
            optimizer.state.clear()

    return hook


class _StandIn(nn.Linear):
    """A two-dimensional "encoder" of one number: what :func:`check_multi_step` builds on."""

    latent_dim = 2

    def __init__(self):
        super().__init__(1, self.latent_dim)


def check_multi_step(settings: MultiStepSettings) -> None:
    """Refuse multi-step settings that cannot train before any work is done: builds the stage
    on stand-in networks of a few parameters, so that each setting is checked by the component
    that uses it (the loss, the target updater, the reset hook), only earlier; their message
    is prefixed with ``multi_step.``. Call it before seeding: the stand-ins draw their weights
    from torch's global RNG.

    Examples:
        >>> check_multi_step(MultiStepSettings(gamma=1.0))
        Traceback (most recent call last):
        ...
        ValueError: multi_step.gamma must lie in (0, 1), got 1.0 (the paper uses 0.75).
    """
    try:
        multi_step_stage(settings, _StandIn(), _StandIn(), 2, sample=None)
    except ValueError as err:
        raise ValueError(f"multi_step.{err}") from None
