"""Encoders on disk and from config: build one from an ``encoder`` config group, save a
trained one with what rebuilds it, load it back; and how much a representation varies."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from torch import nn

from torchrl_simmetric.modules.encoder import CoordConvEncoder
from torchrl_simmetric.modules.mlp_encoder import MLPEncoder
from torchrl_simmetric.utils import ArtifactError, load_checked, save_checked

__all__ = [
    "DATA_INIT_STATES",
    "ENCODER_FORMAT",
    "ENCODER_KINDS",
    "build_encoder",
    "data_init_",
    "latent_spread",
    "load_encoder",
    "save_encoder",
]

#: The two encoders a pretraining run trains: psi (inverse dynamics) and phi (the metric).
ENCODER_KINDS = ("single_step", "multi_step", "autoencoder")
#: Encoder files: version 2 carries a content hash (:func:`~torchrl_simmetric.utils.save_checked`);
#: version 1 files (0.1.x, no hash) are still read.
ENCODER_FORMAT = "torchrl_simmetric.encoder/2"
_ENCODER_FORMAT_V1 = "torchrl_simmetric.encoder/1"
#: How to make an encoder file again.
_RECREATE = (
    "delete the file and the run's summary.json, then rerun `python recipes/pretrain.py out_dir=<run> resume=true` "
    "with the run's settings (or train a new run)"
)
# Saved encoders name their class; files written before the name was saved are CoordConv ones.
_CLASSES = {"CoordConvEncoder": CoordConvEncoder, "MLPEncoder": MLPEncoder}


def save_encoder(encoder: nn.Module, path: str | os.PathLike, *, kind: str, env: dict) -> None:
    """Save ``encoder`` (a :class:`CoordConvEncoder` or :class:`MLPEncoder`) as a state dict
    with what rebuilds it (its class, its config and the env's), atomically."""
    name = type(encoder).__name__
    if name not in _CLASSES:
        raise TypeError(f"save_encoder saves {sorted(_CLASSES)}, got {name}.")
    save_checked(
        {
            "format": ENCODER_FORMAT,
            "kind": kind,
            "encoder_class": name,
            "encoder_config": encoder.config,
            "state_dict": {k: v.detach().cpu() for k, v in encoder.state_dict().items()},
            "env": env,
        },
        path,
        format=ENCODER_FORMAT,
    )


def load_encoder(run_dir: str | os.PathLike, kind: str = "multi_step", *, device: str | torch.device = "cpu"):
    """The trained encoder of a pretraining run, in eval mode.

    Args:
        run_dir: the ``out_dir`` of ``recipes/pretrain.py`` (or an encoder file itself).
        kind: ``"single_step"`` (psi), ``"multi_step"`` (phi) or ``"autoencoder"`` (the
            reconstruction baseline, in runs with ``autoencoder.steps`` > 0).

    Returns:
        an ``nn.Module`` mapping ``observation [B, 3, H, W]`` to latents ``[B, D]``; its
        ``.env`` attribute holds the env name and constructor arguments it was trained on.
    """
    if kind not in ENCODER_KINDS:
        raise ValueError(f"kind must be one of {ENCODER_KINDS}, got {kind!r}.")
    path = Path(run_dir)
    if path.is_dir():
        path = path / f"{kind}_encoder.pt"
    if not path.exists():
        raise FileNotFoundError(
            f"no {kind} encoder at {path}: pass the out_dir of a finished `python "
            "recipes/pretrain.py` run (it writes single_step_encoder.pt and multi_step_encoder.pt, and "
            "autoencoder_encoder.pt with autoencoder.steps=N)."
        )
    blob, _ = load_checked(path, formats=(ENCODER_FORMAT,), recreate=_RECREATE)
    if not isinstance(blob, dict) or blob.get("format") not in (ENCODER_FORMAT, _ENCODER_FORMAT_V1):
        raise ArtifactError(f"{path} is not an encoder saved by torchrl-simmetric; {_RECREATE}.")
    encoder = _CLASSES[blob.get("encoder_class", "CoordConvEncoder")](**blob["encoder_config"])
    encoder.load_state_dict(blob["state_dict"])
    encoder.env = blob["env"]
    return encoder.to(device).eval()


def build_encoder(observation_shape, cfg: Mapping, *, init: str | None = None) -> CoordConvEncoder:
    """The CoordConv encoder of an ``encoder`` config group (``configs/encoder/<env>.yaml``)
    for ``observation_shape``; ``init`` overrides the group's fresh-weight scheme (its
    ``init`` and ``agent_gain``: an override gets that init alone)."""
    return CoordConvEncoder(
        observation_shape,
        latent_dim=int(cfg["latent_dim"]),
        hidden_channels=list(cfg["hidden_channels"]),
        kernel_sizes=list(cfg["kernel_sizes"]),
        pool_after=list(cfg["pool_after"]),
        coordinates=str(cfg.get("coordinates", "absolute")),
        init=init or str(cfg.get("init", "kaiming")),
        agent_gain=1.0 if init else float(cfg.get("agent_gain", 1.0)),
    )


#: How many states ``encoder.data_init: true`` measures a fresh encoder's latents on.
DATA_INIT_STATES = 256


def data_init_(encoder: nn.Module, cfg: Mapping, observations: Callable[[], torch.Tensor]) -> dict | None:
    """With ``data_init: true`` in the ``encoder`` config group, make the fresh ``encoder``
    healthy on the states it will see (:meth:`CoordConvEncoder.init_from_data_` on
    ``observations()``, ~:data:`DATA_INIT_STATES` of them, drawn only then); returns its report,
    or ``None`` when the group does not ask for it (the default: the encoder keeps ``init``)."""
    if not cfg.get("data_init", False):
        return None
    if not hasattr(encoder, "init_from_data_"):
        raise TypeError(f"encoder.data_init=true needs a CoordConvEncoder, got {type(encoder).__name__}.")
    info = encoder.init_from_data_(observations())
    return {"redrawn": len(info["redrawn"]), "constant": len(info["constant"]), "scale": list(info["scale"])}


@torch.no_grad()
def latent_spread(encoder: nn.Module, observations: torch.Tensor) -> float:
    """How much a representation varies at all: the standard deviation of each latent
    dimension across ``observations`` (a batch), averaged over the dimensions (float32).

    A fresh Q head on top of an encoder whose latents barely vary sees nearly constant inputs;
    ``recipes/dqn_her.py latent_scale=unit`` rescales a pretrained encoder so this is 1
    (:func:`torchrl_simmetric.dqn.rescale_latent`).
    """
    device = next(encoder.parameters()).device
    return float(encoder(observations.to(device)).float().std(0).mean())
