"""How long an asyncio event loop goes without looking at its sockets: its turns, timed.

A ticker that sleeps 1 ms and reports how late it woke sees a stall only from its own
deadline on: a 2.5 ms stall that began 0.8 ms before the deadline reads as 1.7 ms. The loop
itself knows better. Each turn it polls the selector, then runs the callbacks that became
ready; nothing new (a datagram, a timer, a task) is taken in until the next poll. The time
from one poll's return to the next poll is therefore a stretch in which the loop could not
respond, whatever filled it (callbacks, a garbage collection, the OS taking the CPU away).
``LoopWatch`` wraps the loop's selector and records those stretches.
"""

from __future__ import annotations

import asyncio
import selectors
import time
from typing import Any


class _TimedSelector:
    """A selector that records the time between its polls (everything else passes through)."""

    def __init__(self, inner: selectors.BaseSelector, turns: list[float]) -> None:
        self._inner = inner
        self._turns = turns
        self._back = 0.0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        """Poll the inner selector; the stretch since the last poll returned is recorded."""
        if self._back:
            self._turns.append(time.perf_counter() - self._back)
        try:
            return self._inner.select(timeout)
        finally:
            self._back = time.perf_counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class LoopWatch:
    """Times every turn of ``loop`` between ``start`` and ``stop`` (a selector event loop).

    ``turns`` holds each stretch [s] from a poll's return to the next poll. On a loop without
    a selector of its own (e.g. a proactor) ``available`` is False and nothing is recorded.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.turns: list[float] = []
        """Seconds from each poll's return to the next poll, in order."""
        self._inner: selectors.BaseSelector | None = getattr(loop, "_selector", None)
        self.available = isinstance(self._inner, selectors.BaseSelector)
        """True when the loop's turns can be timed."""

    def start(self) -> None:
        """Begin timing turns (from the next poll on)."""
        if self.available and self._inner is not None:
            self.turns.clear()
            # The event loop's own selector attribute: the only seam between its polls.
            self._loop._selector = _TimedSelector(self._inner, self.turns)  # type: ignore[attr-defined]

    def stop(self) -> None:
        """Stop timing; the loop gets its own selector back."""
        if self.available and self._inner is not None:
            self._loop._selector = self._inner  # type: ignore[attr-defined]

    def __enter__(self) -> LoopWatch:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
