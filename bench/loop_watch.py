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
import os
import selectors
import time
from array import array
from collections.abc import Callable
from typing import Any

from bench.handle_times import HandleTrace
from bench.spread import Spread
from bench.turn_times import TurnTimes

#: At most this many turns over the threshold keep their times (``LoopWatch.long_spans``).
MAX_LONG_SPANS = 20_000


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
        cpu_turns: Spread,
        long_spans: array[float],
        trace: HandleTrace | None = None,
    ) -> None:
        self._inner = inner
        self._trace = trace
        self._long_spans = long_spans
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
            self._cpu_turns.add(cpu, self._back)
            if self._trace is not None:
                self._trace.ended(self._back, turn, cpu)
            if turn > self._turns.over_s:
                if len(self._long_spans) < 3 * MAX_LONG_SPANS:
                    # Floats in an array, not tuples in a list: tuples kept would count
                    # towards the collector's threshold and set off a collection mid-run.
                    self._long_spans.extend((self._back, turn, cpu))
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
            if self._trace is not None:
                self._trace.polled()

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
        trace: HandleTrace | None = None,
    ) -> None:
        self._loop = loop
        self.trace = trace
        """Where the long turns' callbacks are timed, if anywhere (``bench.handle_times``)."""
        self._items = items
        self._waited: _RunQueueClock | None = None
        self.turns = TurnTimes(over_s=over_s)
        """The turns from each poll's return to the next poll."""
        self.cpu = Spread(over_s=cpu_over_s)
        """The loop thread's CPU time in each of those turns: the work the loop did in it,
        apart from any wait to run (what the loop itself can shorten). In 1 us bins, not
        log ones: one is added every turn, and a log bin's logarithm cost 1.7 us of it."""
        self._long_spans: array[float] = array("d")
        self._inner: selectors.BaseSelector | None = getattr(loop, "_selector", None)
        self.available = isinstance(self._inner, selectors.BaseSelector)
        """True when the loop's turns can be timed."""

    def start(self) -> None:
        """Begin timing turns (from the next poll on)."""
        if self.available and self._inner is not None:
            self.turns.clear()
            self.cpu.clear()
            del self._long_spans[:]
            # Opened here, in the loop's thread: the file is that thread's own.
            self._waited = _RunQueueClock()
            # A trace that could not swap the loop's ready queue would see no callbacks: off.
            traced = self.trace is not None and self.trace.install()
            timed = _TimedSelector(
                self._inner, self.turns, self._items, self._waited, self.cpu, self._long_spans,
                self.trace if traced else None,
            )  # fmt: skip
            # The event loop's own selector attribute: the only seam between its polls.
            self._loop._selector = timed  # type: ignore[attr-defined]

    def long_spans(self) -> list[tuple[float, float, float]]:
        """The turns over ``over_s`` as (began [``time.perf_counter`` s], length [s], the loop
        thread's CPU in it [s]), the first ``MAX_LONG_SPANS`` of them: to set beside what
        else happened then."""
        spans = self._long_spans
        return [(spans[i], spans[i + 1], spans[i + 2]) for i in range(0, len(spans), 3)]

    def stop(self) -> None:
        """Stop timing; the loop gets its own selector back."""
        if self.available and self._inner is not None:
            self._loop._selector = self._inner  # type: ignore[attr-defined]
            if self.trace is not None:
                self.trace.remove()
        if self._waited is not None:
            self._waited.close()
            self._waited = None

    def __enter__(self) -> LoopWatch:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
