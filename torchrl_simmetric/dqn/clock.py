"""Where the DQN loop's time goes, for ``benchmarks/bench_dqn.py``: an optional clock.

The loop times its parts with ``with clock("part"):``. Without a clock it runs with
:data:`NO_CLOCK`, chosen once, whose every call does nothing (a shared ``nullcontext``), so an
untimed run pays no check per step.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, nullcontext

from torch import nn

__all__ = ["NO_CLOCK", "Stopwatch"]

_END = object()


class Stopwatch:
    """Accumulates seconds per part into :attr:`timings`. A part timed inside another (the
    network's forward inside ``loss``) is also added to ``"<outer>/<part>"``.

    Examples:
        >>> clock = Stopwatch()
        >>> with clock("loss"):
        ...     with clock("network_forward"):
        ...         pass
        >>> sorted(clock.timings)
        ['loss', 'loss/network_forward', 'network_forward']
    """

    def __init__(self):
        self.timings: dict = {}
        self._t0: dict[str, float] = {}
        self._open: list[str] = []

    def start(self, name: str) -> None:
        self._t0[name] = time.perf_counter()
        self._open.append(name)

    def stop(self, name: str) -> None:
        seconds = time.perf_counter() - self._t0.pop(name)
        self._open.remove(name)
        self.timings[name] = self.timings.get(name, 0.0) + seconds
        if self._open:
            inner = f"{self._open[-1]}/{name}"
            self.timings[inner] = self.timings.get(inner, 0.0) + seconds

    @contextmanager
    def __call__(self, name: str):
        self.start(name)
        try:
            yield
        finally:
            self.stop(name)

    def timed(self, name: str, iterable: Iterable) -> Iterator:
        """``iterable``'s items, the time spent fetching each (the last, empty fetch included)
        added to ``name``: how a ``for batch in collector:`` loop times its collection."""
        items = iter(iterable)
        while True:
            with self(name):
                item = next(items, _END)
            if item is _END:
                return
            yield item

    def watch(self, module: nn.Module, name: str = "network_forward") -> None:
        """Time every forward pass of ``module`` as ``name``, wherever it runs."""
        module.register_forward_pre_hook(lambda *_: self.start(name))
        module.register_forward_hook(lambda *_: self.stop(name))

    def snapshot(self, name: str, **extra) -> None:
        """Keep a copy of the timings as they stand now under ``name``, with ``extra``."""
        self.timings[name] = {**self.timings, **extra}

    def set(self, name: str, seconds: float) -> None:
        self.timings[name] = seconds


class _NoClock:
    """The clock of an untimed run: every call does nothing."""

    _nothing = nullcontext()

    def __call__(self, name: str):
        return self._nothing

    def timed(self, name: str, iterable: Iterable) -> Iterable:
        return iterable

    def watch(self, module: nn.Module, name: str = "network_forward") -> None:
        pass

    def snapshot(self, name: str, **extra) -> None:
        pass

    def set(self, name: str, seconds: float) -> None:
        pass


#: The clock of an untimed run.
NO_CLOCK = _NoClock()
