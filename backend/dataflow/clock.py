"""The clock seam: real monotonic time for running, a manual clock for fast, exact tests."""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Where the graph gets the time (seconds, monotonic) and how it waits for a deadline."""

    def now(self) -> float:
        """Current time in seconds; only differences matter."""
        ...

    async def sleep_until(self, deadline: float) -> None:
        """Return once ``now() >= deadline`` (at once if it already is)."""
        ...


class MonotonicClock:
    """``time.monotonic``, the clock asyncio's default loop uses, so timers agree with it."""

    __slots__ = ()

    def now(self) -> float:
        """Seconds from ``time.monotonic``."""
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        """Sleep on the event loop until ``deadline``."""
        delay = deadline - time.monotonic()
        while delay > 0.0:
            await asyncio.sleep(delay)
            # The loop may wake a timer up to its clock resolution early; never return early.
            delay = deadline - time.monotonic()


class ManualClock:
    """A clock that only moves when told: ``await advance(dt)`` fires due sleepers in order.

    ``spend(dt)`` moves time without waking anyone, which is how a test says "this callback
    took ``dt`` seconds of compute" to the drift compensation of the scheduler.
    """

    __slots__ = ("_now", "_seq", "_sleepers")

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._seq = itertools.count()
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []

    def now(self) -> float:
        """The manual time."""
        return self._now

    async def sleep_until(self, deadline: float) -> None:
        """Wait until ``advance`` reaches ``deadline``."""
        if deadline <= self._now:
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (deadline, next(self._seq), future))
        await future

    def spend(self, seconds: float) -> None:
        """Move time forward without waking sleepers (simulates compute taking time)."""
        self._now += seconds

    @property
    def sleepers(self) -> int:
        """How many tasks wait on this clock."""
        return sum(1 for *_, future in self._sleepers if not future.done())

    async def advance(self, seconds: float, *, settle_steps: int = 4) -> None:
        """Move time forward by ``seconds``, waking each sleeper at its own deadline, in order.

        After each wake-up the loop gets ``settle_steps`` iterations, enough for a woken task
        to run its callback and go back to sleep (possibly before ``now + seconds``).
        """
        target = self._now + seconds
        # Let tasks that were just created reach their first sleep before time moves.
        for _ in range(settle_steps):
            await asyncio.sleep(0)
        while self._sleepers and self._sleepers[0][0] <= target:
            deadline, _, future = heapq.heappop(self._sleepers)
            if future.done():  # cancelled sleeper
                continue
            self._now = max(self._now, deadline)
            future.set_result(None)
            for _ in range(settle_steps):
                await asyncio.sleep(0)
        self._now = max(self._now, target)
        for _ in range(settle_steps):
            await asyncio.sleep(0)
