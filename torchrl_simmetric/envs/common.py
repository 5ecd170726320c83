"""What the batched, stateful envs of this package share."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.envs import EnvBase

__all__ = ["StatefulBatchedEnv", "check_batch_size", "check_int_params"]


def check_batch_size(env_name: str, batch_size: Sequence[int] | torch.Size, worlds: str = "worlds") -> torch.Size:
    """``batch_size`` as a ``torch.Size``, refused unless it is ``()`` or ``(N,)``."""
    batch_size = torch.Size(batch_size)
    if len(batch_size) > 1:
        raise ValueError(
            f"{env_name} takes batch_size=() or (N,), got {tuple(batch_size)}: flatten your "
            f"{worlds} into one batch dimension."
        )
    return batch_size


def check_int_params(*checks: tuple[str, object, int]) -> None:
    """Refuse any ``(name, value, low)`` whose value is not an integer >= low (bools included)."""
    for name, value, low in checks:
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}.")


class StatefulBatchedEnv(EnvBase):
    """An ``EnvBase`` that simulates all its worlds itself and whose ``_reset`` returns the
    current state of *every* world (the reset ones and the others alike).

    That makes a partial reset cheap: the reset output can replace the entries of the caller's
    tensordict as they are. TorchRL's generic merge would instead run a ``where`` over every
    entry of the batch, which for image observations costs more than the step itself.
    """

    def _reset_proc_data(self, tensordict, tensordict_reset):
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None or bool(reset.all()):
            return super()._reset_proc_data(tensordict, tensordict_reset)
        self._complete_done(self.full_done_spec, tensordict_reset)
        self._reset_check_done(tensordict, tensordict_reset)
        tensordict.pop("_reset")
        tensordict.update(tensordict_reset)  # entries absent from the reset output stay as they were
        return tensordict
