"""Pretraining of the single-step encoder psi and the multi-step encoder phi (paper Sec. 4,
appendix A.2), and loading the trained encoders back.

| module | holds |
|---|---|
| ``settings`` | :class:`PretrainSettings` and its groups: data, single step, multi step, autoencoder |
| ``stages`` | the two :class:`~torchrl_simmetric.pretrain.loop.Stage` builders, :func:`check_multi_step` |
| ``loop`` | :func:`~torchrl_simmetric.pretrain.loop.train_stage`: the resumable loop both stages run (Algorithm 1) |
| ``init`` | how phi starts (``multi_step.init``): :func:`init_from_base`, :func:`scale_to_mean_distance` |
| ``run`` | :func:`run_pretraining`: ``recipes/pretrain.py`` less its config (``config.py``) and analysis |
"""

from torchrl_simmetric.modules.io import ENCODER_KINDS, build_encoder, load_encoder, save_encoder
from torchrl_simmetric.pretrain.init import SMALL_START, init_from_base, scale_to_mean_distance
from torchrl_simmetric.pretrain.run import run_pretraining
from torchrl_simmetric.pretrain.settings import (
    PHI_INITS,
    AutoencoderSettings,
    DataSettings,
    MultiStepSettings,
    PretrainSettings,
    SingleStepSettings,
)
from torchrl_simmetric.pretrain.stages import check_multi_step, multi_step_data, multi_step_stage, single_step_stage

__all__ = [
    "ENCODER_KINDS",
    "PHI_INITS",
    "SMALL_START",
    "AutoencoderSettings",
    "DataSettings",
    "MultiStepSettings",
    "PretrainSettings",
    "SingleStepSettings",
    "build_encoder",
    "check_multi_step",
    "init_from_base",
    "load_encoder",
    "multi_step_data",
    "multi_step_stage",
    "run_pretraining",
    "save_encoder",
    "scale_to_mean_distance",
    "single_step_stage",
]
