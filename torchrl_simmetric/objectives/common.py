"""What the transition losses share: the keys they read."""

from __future__ import annotations

from dataclasses import dataclass

from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

__all__ = ["TransitionLoss"]


class TransitionLoss(LossModule):
    """A TorchRL loss on ``(observation, action, next observation)`` transitions."""

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with :meth:`set_keys`."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")

    default_keys = _AcceptedKeys

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.observation, keys.action, keys.next_observation]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """No value estimator: nothing to forward the keys to."""
