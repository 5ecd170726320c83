"""What the batched, stateful envs of this package share."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs import EnvBase

__all__ = ["StatefulBatchedEnv", "check_action", "check_batch_size", "check_int_params"]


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


def check_action(
    action: torch.Tensor | None,
    *,
    env_name: str,
    batch_size: torch.Size,
    num_actions: int,
    device: torch.device,
    world: str = "world",
    hint: str = "",
) -> torch.Tensor:
    """A step's ``"action"`` entry as int64 ``[N]`` on ``device``, refused (with a message that
    says what to do) when it is missing, of another shape than ``batch_size``, not of an
    integer dtype or outside ``[0, num_actions)``.

    Args:
        action: the entry, or None when the tensordict has none.

    Keyword Args:
        env_name: the env's class name, for the messages.
        batch_size: the env's batch size.
        num_actions: the number of actions.
        device: where the checked actions go.
        world: what one element of the batch is called (``"world"``, ``"arena"``).
        hint: put before ``int64 actions`` in the message for a missing entry.

    Examples:
        >>> check_action(torch.tensor([1, 3]), env_name="Env", batch_size=torch.Size([2]), num_actions=4,
        ...              device=torch.device("cpu"))
        tensor([1, 3])
    """
    if action is None:
        raise KeyError(f'{env_name}.step needs an "action" entry: {hint}int64 actions in [0, {num_actions}).')
    if tuple(action.shape) != tuple(batch_size):
        raise ValueError(
            f"action must have shape {tuple(batch_size)} (one int per {world}), got "
            f"{tuple(action.shape)}: pass class indices, not one-hot vectors or a time dim."
        )
    if action.is_floating_point() or action.dtype == torch.bool or action.is_complex():
        raise TypeError(f"action must be an integer tensor, got {action.dtype}: cast it with .long().")
    action = action.reshape(-1).to(device, torch.int64)
    if num_actions & (num_actions - 1) == 0:
        # x & -n is non-zero exactly when x lies outside [0, n) for n a power of two: one
        # operation instead of two comparisons on the hot path.
        out_of_range = bool(action.bitwise_and(-num_actions).any())
    else:
        out_of_range = bool(((action < 0) | (action >= num_actions)).any())
    if out_of_range:
        bad = action[(action < 0) | (action >= num_actions)][:5].tolist()
        raise ValueError(f"actions must lie in [0, {num_actions}), got {bad}.")
    return action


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


def goal_task_specs(num_actions: int, shape: torch.Size, device) -> tuple[Categorical, Bounded, Composite]:
    """The action, reward and done specs both navigation envs share: one int64 action index,
    a reward in [-1, 0] and the done / terminated / truncated flags, for batch ``shape``."""
    action = Categorical(num_actions, shape=shape, dtype=torch.int64, device=device)
    reward = Bounded(-1.0, 0.0, shape=(*shape, 1), dtype=torch.float32, device=device)
    flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device)
    done = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=device)
    return action, reward, done
