"""What the transition losses share: the keys they read."""

from __future__ import annotations

from dataclasses import dataclass

from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_simmetric.objectives._inputs import no_value_estimator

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

    _out_keys: list[NestedKey] | None = None  # set by select_out_keys

    @property
    def out_keys(self) -> list[NestedKey]:
        """The entries :meth:`forward` writes: loss terms, then diagnostics."""
        return self._default_out_keys() if self._out_keys is None else self._out_keys

    @out_keys.setter
    def out_keys(self, values) -> None:  # select_out_keys
        self._out_keys = list(values)

    def _default_out_keys(self) -> list[NestedKey]:
        raise NotImplementedError

    def make_value_estimator(self, value_type=None, **hyperparams):
        raise no_value_estimator(self)
