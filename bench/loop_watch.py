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
import math
import selectors
import time
from dataclasses import dataclass, field
from typing import Any

# Turns are binned on a log scale (1 % wide bins from 1 us to 100 s): a 600 s run has
# millions of turns, and a list of them all would grow without bound. Quantiles come back
# within a bin (1 %); the longest turn and the count over a threshold are exact.
_LOW_S = 1e-6
_RATIO = 1.01
_BINS = int(math.log(1e2 / _LOW_S) / math.log(_RATIO)) + 2
_PER_LOG = 1.0 / math.log(_RATIO)


@dataclass
class TurnTimes:
    """Turns of a loop [s] kept in a bounded histogram, with the longest turn exactly."""

    over_s: float = 0.002
    """The threshold ``over`` counts turns above."""
    count: int = 0
    """How many turns were recorded."""
    over: int = 0
    """How many turns lasted longer than ``over_s``."""
    max_s: float = 0.0
    """The longest turn."""
    max_began: float = 0.0
    """``time.perf_counter()`` when the longest turn began."""
    bins: list[int] = field(default_factory=lambda: [0] * _BINS)
    """Counts per log-spaced bin (bin 0 holds everything below 1 us)."""

    def add(self, began: float, turn_s: float) -> None:
        """Record one turn that began at ``began`` and lasted ``turn_s``."""
        self.count += 1
        if turn_s > self.over_s:
            self.over += 1
        if turn_s > self.max_s:
            self.max_s = turn_s
            self.max_began = began
        at = int(math.log(turn_s / _LOW_S) * _PER_LOG) + 1 if turn_s > _LOW_S else 0
        self.bins[min(at, _BINS - 1)] += 1

    def quantile(self, q: float) -> float:
        """The turn [s] at rank ``int(q * (count - 1))`` of the ordered turns (bin's upper edge)."""
        if not self.count:
            return 0.0
        rank = int(q * (self.count - 1))
        seen = 0
        for at, n in enumerate(self.bins):
            seen += n
            if seen > rank:
                return min(_LOW_S * _RATIO**at, self.max_s)
        return self.max_s

    def clear(self) -> None:
        """Forget every turn."""
        self.count = self.over = 0
        self.max_s = self.max_began = 0.0
        self.bins = [0] * _BINS


class _TimedSelector:
    """A selector that records the time between its polls (everything else passes through)."""

    def __init__(self, inner: selectors.BaseSelector, turns: TurnTimes) -> None:
        self._inner = inner
        self._turns = turns
        self._back = 0.0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        """Poll the inner selector; the stretch since the last poll returned is recorded."""
        if self._back:
            self._turns.add(self._back, time.perf_counter() - self._back)
        try:
            return self._inner.select(timeout)
        finally:
            self._back = time.perf_counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class LoopWatch:
    """Times every turn of ``loop`` between ``start`` and ``stop`` (a selector event loop).

    ``turns`` holds the stretches [s] from a poll's return to the next poll, binned (bounded
    memory however long the run). On a loop without a selector of its own (e.g. a proactor)
    ``available`` is False and nothing is recorded.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, over_s: float = 0.002) -> None:
        self._loop = loop
        self.turns = TurnTimes(over_s=over_s)
        """The turns from each poll's return to the next poll."""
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
