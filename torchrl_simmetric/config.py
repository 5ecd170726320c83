"""Helpers shared by the Hydra recipes (config -> objects)."""
from __future__ import annotations

from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

__all__ = ["env_kwargs", "resolve_device", "to_yaml"]

#: Keys of an ``env`` config group that are not constructor arguments.
_ENV_META_KEYS = ("name",)


def env_kwargs(env_cfg: DictConfig | dict) -> dict[str, Any]:
    """The env constructor arguments of an ``env`` config group (drops ``name``)."""
    cfg = OmegaConf.to_container(env_cfg, resolve=True) if isinstance(env_cfg, DictConfig) else dict(env_cfg)
    return {k: v for k, v in cfg.items() if k not in _ENV_META_KEYS}


def resolve_device(device: str | None) -> torch.device:
    """``"auto"`` -> CUDA if available else CPU; otherwise the named device, checked."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device} was requested but CUDA is not available: use device=cpu.")
    return dev


def to_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)
