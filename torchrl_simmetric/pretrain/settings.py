"""The settings of pretraining, as typed values: the defaults of ``recipes/pretrain.py``'s config
(:func:`torchrl_simmetric.schema.pretrain_schema`), which reaches them through
:func:`torchrl_simmetric.config.pretrain_settings_from_config`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from torchrl_simmetric.data.dataset import CollectionSettings
from torchrl_simmetric.modules.heads import HEAD_INPUTS
from torchrl_simmetric.utils import check_int

__all__ = [
    "PHI_INITS",
    "AutoencoderSettings",
    "DataSettings",
    "MultiStepSettings",
    "PretrainSettings",
    "SingleStepSettings",
]

#: multi_step.init: how phi starts (see MultiStepSettings.init).
PHI_INITS = ("fresh", "torch", "psi", "small")


def _check_budget(name: str, steps: int, lr: float) -> None:
    if int(steps) < 1 or not float(lr) > 0:
        raise ValueError(f"{name}.steps must be >= 1 and {name}.lr > 0, got {steps} and {lr}.")


@dataclass(kw_only=True)
class DataSettings(CollectionSettings):
    """The transitions both stages train on: a dataset folder, or one collected into the run
    folder first with the collection settings inherited from
    :class:`~torchrl_simmetric.data.CollectionSettings` (the names of ``recipes/collect.py``;
    the run's ``seed``, ``device`` and ``progress`` are used for it too).

    The env's name is checked against the dataset's, and the collection settings by
    :func:`~torchrl_simmetric.data.collect_dataset`.
    """

    dataset: str | None = None  # a folder from recipes/collect.py; None: collect one into out_dir/dataset


@dataclass(kw_only=True)
class SingleStepSettings:
    """The single-step stage: psi + the inverse model ID, eq. 5. ``steps`` and ``lr`` are
    checked here (no component does); ``from_run`` when it is loaded.

    Examples:
        >>> SingleStepSettings().lr, SingleStepSettings().head_inputs
        (0.0005, 'difference')
        >>> SingleStepSettings(steps=0)
        Traceback (most recent call last):
        ...
        ValueError: single_step.steps must be >= 1 and single_step.lr > 0, got 0 and 0.0005.
        >>> SingleStepSettings(stop_accuracy=97)
        Traceback (most recent call last):
        ...
        ValueError: single_step.stop_accuracy must lie in (0, 1] or be null (never stop early), got 97.
    """

    steps: int = 1_000  # paper: 500_000 (preset=paper); a cap when stop_accuracy ends the stage
    lr: float = 5e-4  # deviation: paper 2e-4 (preset=paper); docs/pretraining.md#psis-plateau
    # + forward_coef x a latent forward-model MSE in psi's loss (the released code's 0.8)
    forward_coef: float = 0.8  # deviation: paper 0 (preset=paper); docs/results.md#fig-2-differences
    # what the inverse model reads: "difference" [z, z' - z] | "pair" [z, z'] (the paper's)
    head_inputs: str = "difference"  # deviation: paper pair (preset=paper); docs/pretraining.md#psis-plateau
    # End the stage early once the inverse model's accuracy over a logging window reaches this
    # (None: train all ``steps``, the paper and the default; docs/results.md#psi-locality)
    stop_accuracy: float | None = None
    # A finished run folder: reuse its psi (and its dataset when there is no dataset) and train
    # only phi, e.g. to compare multi-step variants on one psi.
    from_run: str | None = None

    def __post_init__(self) -> None:
        _check_budget("single_step", self.steps, self.lr)
        if self.head_inputs not in HEAD_INPUTS:
            raise ValueError(
                f"single_step.head_inputs must be one of {', '.join(HEAD_INPUTS)}, got {self.head_inputs!r}."
            )
        if self.stop_accuracy is not None and not 0 < float(self.stop_accuracy) <= 1:
            raise ValueError(
                f"single_step.stop_accuracy must lie in (0, 1] or be null (never stop early), got {self.stop_accuracy}."
            )


@dataclass(kw_only=True)
class MultiStepSettings:
    """The multi-step stage: phi + the forward model P, eqs. 2-4 and Algorithm 1.

    ``steps``, ``lr`` and ``init`` are checked here (no component does); the others by the
    components that use them (:class:`~torchrl_simmetric.objectives.RecursiveMetricLoss`,
    :class:`~torchrl_simmetric.objectives.FusedSoftUpdate` for ``tau``, the reset hook), which
    :func:`~torchrl_simmetric.pretrain.check_multi_step` builds before any work.

    Examples:
        >>> MultiStepSettings().gamma, MultiStepSettings().base_scale
        (0.75, 'batch_mean')
    """

    steps: int = 2_300  # paper: 500_000 (preset=paper)
    lr: float = 1e-4  # paper: 1e-4
    tau: float = 0.005  # paper: 0.005 (SoftUpdate)
    gamma: float = 0.75  # paper: 0.75
    action_reduction: str = "mean"  # paper: mean; max = bisimulation-style
    pairs: str = "all"  # paper: all B x B pairs; permutation = DBC-style
    distance_loss: str = "mse"  # paper eq. 3: mse; released code: smooth_l1; relative | log (docs/fidelity.md)
    transition: str = "deterministic"  # or gaussian (closed-form W2; latent_model only)
    # paper: latent_model (forward model P, eq. 4) | successors (the true next observation of
    # every action, no model) | same_action (pairs with equal stored actions) | coupled_walk
    # (n-step sample along a shared random walk)
    targets: str = "latent_model"
    walk_steps: int = 4  # coupled_walk: steps of the walk (the bootstrapped tail weighs gamma^n)
    walk_groups: int = 1  # coupled_walk: random action sequences per batch (pairs within one only)
    # torch: a new encoder with PyTorch's default init (the paper does not say), whose distances
    # start near 0 | fresh: encoder.init | psi: psi's weights scaled to
    # mean distance 1 | small: a new encoder scaled to mean distance 0.01
    init: str = "torch"
    reset_model_every: int | None = None  # latent_model: re-initialise P every N steps (None: never, the paper)
    # Extra pair terms, each with its weight (0: off, the paper): obstacle: the state vs. the
    # same state with one more obstacle (obstacle_near: at L1 distance d w.p. ~ 1/d); move: vs.
    # the agent one cell away (Nav2D).
    partners: Mapping[str, float] = field(default_factory=lambda: {"obstacle": 0.0, "obstacle_near": 0.0, "move": 0.0})
    partner_rows: int | None = None  # train the pair terms on the first N samples' partners only (None: all)
    partner_loss: str | None = None  # the pair terms' error: mse | smooth_l1 | relative | log (None: distance_loss)
    relative_floor: float = 1e-3  # distance_loss=relative|log: floor e, in units of the mean target
    # deviation: paper uses none; C / batch mean keeps the target's scale near 1, without which
    # phi learns no picture in a CPU budget (docs/fidelity.md)
    base_scale: str = "batch_mean"
    # phi's stage precision, as for autocast (none = fp32 | auto | bf16 | fp16; null: the run's
    # autocast); fp32 by default, bf16 rounds away the small distances phi learns (docs/pretraining.md#precision)
    autocast: str | None = "none"

    def __post_init__(self) -> None:
        _check_budget("multi_step", self.steps, self.lr)
        if self.init not in PHI_INITS:
            raise ValueError(f"multi_step.init must be one of {', '.join(PHI_INITS)}, got {self.init!r}.")


@dataclass(kw_only=True)
class AutoencoderSettings:
    """The reconstruction baseline: a third encoder of the same architecture, trained with
    :class:`~torchrl_simmetric.objectives.ReconstructionLoss` (pixel MSE through a
    :class:`~torchrl_simmetric.modules.PixelDecoder`) on the same data, after psi and phi.
    ``steps=0`` (the default) trains none.

    Examples:
        >>> AutoencoderSettings().steps
        0
    """

    steps: int = 0  # 0: no autoencoder (the paper has none)
    lr: float = 1e-3  # Adam's learning rate for the encoder and the decoder

    def __post_init__(self) -> None:
        check_int("autoencoder.steps", self.steps, minimum=0)
        if not float(self.lr) > 0:
            raise ValueError(f"autoencoder.lr must be > 0, got {self.lr}.")


@dataclass(kw_only=True)
class PretrainSettings:
    """What :func:`~torchrl_simmetric.pretrain.run_pretraining` trains with (paper Sec. 4,
    appendix A.2): the data, the encoders' architecture, both stages, and the run's own
    settings. ``autocast`` is checked by :func:`~torchrl_simmetric.precision.resolve_autocast`,
    ``logger`` when the logger is made.

    Examples:
        >>> encoder = {"latent_dim": 16, "hidden_channels": [8] * 5, "kernel_sizes": [1, 1, 1, 3, 3, 3],
        ...            "pool_after": [1, 1, 1, 2, 2, 1]}
        >>> settings = PretrainSettings(data=DataSettings(env_kwargs={"grid_size": 8}), encoder=encoder)
        >>> settings.batch_size, settings.multi_step.targets
        (128, 'latent_model')
    """

    data: DataSettings
    encoder: Mapping  # the architecture of psi and phi (configs/encoder/<env>.yaml)
    single_step: SingleStepSettings = field(default_factory=SingleStepSettings)
    multi_step: MultiStepSettings = field(default_factory=MultiStepSettings)
    autoencoder: AutoencoderSettings = field(default_factory=AutoencoderSettings)
    batch_size: int = 128  # paper: 128
    # paper: psi first, then phi on the frozen psi | True: both trained together for multi_step.steps,
    # C from the psi being trained (the released code)
    side_by_side: bool = False
    # psi's and the autoencoder's precision (phi's: multi_step.autocast): auto = bf16 where the device
    # runs it natively (CUDA with bf16, a CPU with amx_bf16/avx512_bf16), fp32 elsewhere; bf16 | none force it
    autocast: str | None = "auto"
    log_every: int = 50  # steps between log lines (0: at the end of a stage only)
    checkpoint_every: int = 250  # steps between checkpoints (0: at the end of a stage only)
    logger: str | None = "csv"  # csv | tensorboard | none
    seed: int = 0
    device: str | torch.device = "cpu"
    resume: bool = False  # continue the run folder's stages from their checkpoints
    progress: bool = True
    config: dict | None = None  # recorded in summary.json (and a collected dataset): the recipe's resolved config

    def __post_init__(self) -> None:
        check_int("batch_size", self.batch_size, minimum=2)  # pairs of states need two
        # 0 switches an interval off: logged / checkpointed at the end of a stage only
        check_int("log_every", self.log_every, minimum=0)
        check_int("checkpoint_every", self.checkpoint_every, minimum=0)
        check_int("seed", self.seed, minimum=0)
        if self.side_by_side and self.multi_step.init == "psi":
            raise ValueError(
                "side_by_side=true trains psi alongside phi, so multi_step.init=psi would copy an untrained psi: "
                "use multi_step.init=torch, fresh or small, or train psi first (side_by_side=false)."
            )
