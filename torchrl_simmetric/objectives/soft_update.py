"""TorchRL's ``SoftUpdate`` with its step as one fused kernel call."""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate

__all__ = ["FusedSoftUpdate"]


class FusedSoftUpdate(SoftUpdate):
    """``SoftUpdate`` (same arguments, same result) whose :meth:`step` is a single
    ``torch._foreach_lerp_`` over every (target, source) pair.

    TorchRL's own step walks the parameter tensordicts and builds ``.data`` views of them on
    every call: about 1.1 ms per step for the 0.3 M-parameter Q-network of ``dqn.py`` on this
    CPU, against 0.1 ms for the fused call, which matters when a target update follows each
    environment step. The leaf tensors are gathered once, at :meth:`init_`; parameters that are
    later *replaced* (rather than written in place, as ``load_state_dict`` and optimisers do)
    need a new updater.
    """

    def __init__(self, loss_module, *, eps: float | None = None, tau: float | None = None):
        if tau is not None and not 0.0 < float(tau) <= 1.0:
            raise ValueError(f"tau must lie in (0, 1], got {tau!r} (the paper uses 0.005; 1 copies the weights).")
        super().__init__(loss_module, eps=eps, tau=tau)

    def init_(self) -> None:
        super().init_()
        # init_ keeps matching keys in _sources and _targets (the latter prefixed "target_").
        targets, sources = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            target = self._targets[("target_" + key[0], *key[1:])]
            targets.append(target.data)
            sources.append(source.data)
        self._target_leaves, self._source_leaves = targets, sources

    @torch.no_grad()
    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialised (init_()) before step().")
        torch._foreach_lerp_(self._target_leaves, self._source_leaves, 1.0 - self.eps)
