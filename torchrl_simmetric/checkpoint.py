"""Checkpoints that resume where a run stopped: a training loop's state plus the torch, CUDA,
numpy and python RNG states, written atomically. Shared by
:func:`~torchrl_simmetric.pretrain.loop.train_stage` and :func:`~torchrl_simmetric.dqn.train_dqn_her`."""

from __future__ import annotations

import os
import random
from collections.abc import Mapping

import numpy as np
import torch

from torchrl_simmetric.utils import ArtifactError, load_checked, save_checked

__all__ = ["CHECKPOINT_FORMAT", "load_checkpoint", "rng_state", "save_checkpoint", "set_rng_state"]

#: The checkpoint format: the state dict inside a content-checked file (:func:`save_checked`).
#: Checkpoints of 0.1.x (plain ``torch.save``, no format) are still read.
CHECKPOINT_FORMAT = "torchrl_simmetric.checkpoint/2"


def rng_state() -> dict:
    """The global RNG states: ``torch_rng``, ``cuda_rng`` (None without CUDA), ``numpy_rng``,
    ``python_rng``."""
    return {
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "numpy_rng": np.random.get_state(),
        "python_rng": random.getstate(),
    }


def set_rng_state(state: Mapping) -> None:
    """Restore the RNG states of :func:`rng_state` found in ``state`` (checkpoints written
    before numpy's and python's were saved hold only torch's and CUDA's)."""
    torch.set_rng_state(state["torch_rng"])
    if state.get("cuda_rng") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda_rng"])
    if state.get("numpy_rng") is not None:
        np.random.set_state(state["numpy_rng"])
    if state.get("python_rng") is not None:
        random.setstate(state["python_rng"])


def save_checkpoint(path: str | os.PathLike, state: Mapping) -> None:
    """Save ``state`` with the RNG states added (:func:`rng_state`), atomically (a crash never
    leaves half a file) and with a content hash (:func:`load_checkpoint` refuses a changed file).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> save_checkpoint(path, {"step": 3})
        >>> drawn = torch.rand(2)
        >>> load_checkpoint(path)["step"]
        3
        >>> torch.equal(torch.rand(2), drawn)  # the RNG is back where it was saved
        True
    """
    save_checked({**state, **rng_state()}, path, format=CHECKPOINT_FORMAT)


def load_checkpoint(path: str | os.PathLike, *, restore_rng: bool = True, recreate: str | None = None) -> dict:
    """The state saved by :func:`save_checkpoint` at ``path``, its RNG states restored (unless
    ``restore_rng=False``: to read a checkpoint without resuming from it).

    Loaded on the CPU: the RNG states must stay CPU tensors, and ``load_state_dict`` moves the
    rest to where the modules are. A corrupt or changed file raises
    :class:`~torchrl_simmetric.utils.ArtifactError` naming it and ``recreate``.
    """
    recreate = recreate or f"delete {path} and rerun with resume=true (the stage starts again from its beginning)"
    state, _ = load_checked(path, formats=(CHECKPOINT_FORMAT,), recreate=recreate)
    if not isinstance(state, dict) or "torch_rng" not in state:
        raise ArtifactError(f"{path} is not a torchrl-simmetric checkpoint; {recreate}.")
    if restore_rng:
        set_rng_state(state)
    return state
