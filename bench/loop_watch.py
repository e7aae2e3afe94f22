"""How long an asyncio event loop goes without looking at its sockets: its turns, timed.

A ticker that sleeps 1 ms and reports how late it woke sees a stall only from its own
deadline on: a 2.5 ms stall that began 0.8 ms before the deadline reads as 1.7 ms. The loop
itself knows better. Each turn it polls the selector, then runs the callbacks that became
ready; nothing new (a datagram, a timer, a task) is taken in until the next poll. The time
from one poll's return to the next poll is therefore a stretch in which the loop could not
respond, whatever filled it (callbacks, a garbage collection, the OS taking the CPU away).
``LoopWatch`` wraps the loop's selector and records those stretches.

For each turn over the threshold it also keeps what filled it: the loop thread's CPU time,
its wait in the OS's run queue (ready to run, another process on the core; Linux's
``/proc/thread-self/schedstat``) and how many items (frames) the turn handled. A turn whose
wall time is mostly run-queue wait was preempted; one mostly CPU was work (a backlog).
"""

from __future__ import annotations

import asyncio
import math
import os
import selectors
import time
from collections.abc import Callable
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
    long_wall_s: float = 0.0
    """Sum of the turns over ``over_s``."""
    long_cpu_s: float = 0.0
    """The loop thread's CPU time within them."""
    long_wait_s: float = 0.0
    """Its wait in the run queue within them (0 where the OS does not say)."""
    long_items: int = 0
    """Items (frames) they handled."""
    preempted: int = 0
    """Turns over ``over_s`` spent more than half in the run queue."""
    busy: int = 0
    """Turns over ``over_s`` spent more than half on the CPU."""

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

    def add_long(self, turn_s: float, cpu_s: float, wait_s: float, items: int) -> None:
        """What filled a turn over ``over_s`` (after ``add`` recorded its length)."""
        self.long_wall_s += turn_s
        self.long_cpu_s += cpu_s
        self.long_wait_s += wait_s
        self.long_items += items
        self.preempted += wait_s > 0.5 * turn_s
        self.busy += cpu_s > 0.5 * turn_s

    def long_turns(self) -> dict[str, float | int]:
        """The turns over ``over_s``: their count, mean wall, CPU and run-queue times [ms],
        mean items handled, and how many were mostly preempted or mostly busy."""
        n = self.over
        return {
            "turns": n,
            "wall_ms_mean": self.long_wall_s / n * 1e3 if n else 0.0,
            "cpu_ms_mean": self.long_cpu_s / n * 1e3 if n else 0.0,
            "run_queue_ms_mean": self.long_wait_s / n * 1e3 if n else 0.0,
            "frames_mean": self.long_items / n if n else 0.0,
            "preempted": self.preempted,
            "busy": self.busy,
        }

    def quantile(self, q: float) -> float:
        """The turn [s] at rank ``int(q * (count - 1))`` of the ordered turns (bin's upper edge)."""
        if not self.count:
            return 0.0
        rank = int(q * (self.count - 1))
        seen = 0
        for at, n in enumerate(self.bins):
            seen += n
            if seen > rank:
                return min(self.bin_top_s(at), self.max_s)
        return self.max_s

    @staticmethod
    def bin_top_s(at: int) -> float:
        """The upper edge [s] of bin ``at``."""
        return float(_LOW_S * _RATIO**at)

    def clear(self) -> None:
        """Forget every turn."""
        self.count = self.over = 0
        self.max_s = self.max_began = 0.0
        self.bins = [0] * _BINS
        self.long_wall_s = self.long_cpu_s = self.long_wait_s = 0.0
        self.long_items = self.preempted = self.busy = 0


class _RunQueueClock:
    """The calling thread's total wait in the run queue [s], from /proc/thread-self/schedstat
    (its second field, in ns); 0.0 always where there is no such file."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def __call__(self) -> float:
        if self._fd is None:
            return 0.0
        try:
            return int(os.pread(self._fd, 128, 0).split()[1]) * 1e-9
        except (OSError, IndexError, ValueError):
            return 0.0

    def close(self) -> None:
        """Close the file."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


class _TimedSelector:
    """A selector that records the time between its polls (everything else passes through)."""

    def __init__(
        self,
        inner: selectors.BaseSelector,
        turns: TurnTimes,
        items: Callable[[], int],
        waited: _RunQueueClock,
        cpu_turns: TurnTimes,
    ) -> None:
        self._inner = inner
        self._turns = turns
        self._cpu_turns = cpu_turns
        self._items = items
        self._waited = waited
        self._back = self._cpu = self._wait = 0.0
        self._count = 0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        """Poll the inner selector; the stretch since the last poll returned is recorded."""
        if self._back:
            turn = time.perf_counter() - self._back
            cpu = time.thread_time() - self._cpu
            self._turns.add(self._back, turn)
            self._cpu_turns.add(self._back, cpu)
            if turn > self._turns.over_s:
                self._turns.add_long(
                    turn,
                    cpu,
                    self._waited() - self._wait,
                    self._items() - self._count,
                )
        try:
            return self._inner.select(timeout)
        finally:
            self._back = time.perf_counter()
            self._cpu = time.thread_time()
            self._wait = self._waited()
            self._count = self._items()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class LoopWatch:
    """Times every turn of ``loop`` between ``start`` and ``stop`` (a selector event loop).

    ``turns`` holds the stretches [s] from a poll's return to the next poll, binned (bounded
    memory however long the run), and ``cpu`` the loop thread's CPU time in each (turns over
    ``cpu_over_s`` counted). On a loop without a selector of its own (e.g. a proactor)
    ``available`` is False and nothing is recorded. ``items`` counts what the loop has
    handled so far (e.g. frames), for the long turns' share of it.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        over_s: float = 0.002,
        items: Callable[[], int] = lambda: 0,
        cpu_over_s: float = 0.001,
    ) -> None:
        self._loop = loop
        self._items = items
        self._waited: _RunQueueClock | None = None
        self.turns = TurnTimes(over_s=over_s)
        """The turns from each poll's return to the next poll."""
        self.cpu = TurnTimes(over_s=cpu_over_s)
        """The loop thread's CPU time in each of those turns: the work the loop did in it,
        apart from any wait to run (what the loop itself can shorten)."""
        self._inner: selectors.BaseSelector | None = getattr(loop, "_selector", None)
        self.available = isinstance(self._inner, selectors.BaseSelector)
        """True when the loop's turns can be timed."""

    def start(self) -> None:
        """Begin timing turns (from the next poll on)."""
        if self.available and self._inner is not None:
            self.turns.clear()
            self.cpu.clear()
            # Opened here, in the loop's thread: the file is that thread's own.
            self._waited = _RunQueueClock()
            timed = _TimedSelector(self._inner, self.turns, self._items, self._waited, self.cpu)
            # The event loop's own selector attribute: the only seam between its polls.
            self._loop._selector = timed  # type: ignore[attr-defined]

    def stop(self) -> None:
        """Stop timing; the loop gets its own selector back."""
        if self.available and self._inner is not None:
            self._loop._selector = self._inner  # type: ignore[attr-defined]
        if self._waited is not None:
            self._waited.close()
            self._waited = None

    def __enter__(self) -> LoopWatch:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
