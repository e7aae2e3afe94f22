"""What ran in an event loop's long turns: each callback's own wall and CPU time.

A selector event loop's turn polls, queues the callbacks that became ready (``loop._ready``)
and runs them one by one, taking each with ``popleft``. ``HandleTrace`` swaps that queue for
one whose ``popleft`` notes the time: the span from one ``popleft`` to the next is the
previous callback's own run, and the span from the poll's return to the first ``popleft`` is
the turn's event handling (``<events>``). For a turn longer than ``over_s`` it keeps the
callbacks that took the most CPU (the loop thread's ``time.thread_time``), named by what they
call, in a bounded list. It costs about a microsecond per callback, so benchmarks turn it on
only to look (``run_flow_bench(trace_handles=True)``).
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

#: Turns kept (the first ones over the threshold).
MAX_TURNS = 200
#: Callbacks kept per turn (the most CPU first).
TOP = 4


@dataclass(frozen=True, slots=True)
class LongTurn:
    """A turn over the threshold and what took its time."""

    began: float
    """When the turn began (``time.perf_counter`` s)."""
    wall_s: float
    """Its length [s]."""
    cpu_s: float
    """The loop thread's CPU in it [s]."""
    callbacks: int
    """How many callbacks it ran."""
    top: tuple[tuple[str, float, float], ...]
    """The callbacks with the most CPU: (name, wall [s], CPU [s]), the most first."""


def handle_name(handle: Any) -> str:
    """What a loop handle calls: the task's coroutine for a task's step, else the callback."""
    if isinstance(handle, str):
        return handle
    callback = getattr(handle, "_callback", None)
    owner = getattr(callback, "__self__", None)
    if isinstance(owner, asyncio.Task):
        coro = owner.get_coro()
        return f"task {getattr(coro, '__qualname__', type(coro).__name__)}"
    return str(getattr(callback, "__qualname__", type(callback).__name__))


class _TimedReady(deque[Any]):
    """The loop's ready queue, telling the trace when each callback is taken."""

    def __init__(self, items: deque[Any], trace: HandleTrace) -> None:
        super().__init__(items)
        self.trace = trace

    def popleft(self) -> Any:
        """Take the next callback; the one before it has just finished."""
        handle = super().popleft()
        self.trace.taken(handle)
        return handle


class HandleTrace:
    """Callbacks' own times in the turns over ``over_s`` of ``loop`` (``install``/``remove``;
    ``LoopWatch`` tells it where turns begin and end)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, over_s: float = 0.002) -> None:
        self._loop = loop
        self.over_s = over_s
        self.turns: list[LongTurn] = []
        """The first ``MAX_TURNS`` turns over ``over_s``."""
        self.busy_turns: list[LongTurn] = []
        """The first ``MAX_TURNS`` turns with over ``over_s`` of the loop thread's CPU (the
        ones that look like work; on a loaded machine the others are mostly waits to run)."""
        self.dropped = 0
        """Turns over ``over_s`` past the list's bound."""
        self.busy_dropped = 0
        """Turns with over ``over_s`` of CPU past ``busy_turns``' bound."""
        self._ran: list[tuple[Any, float, float]] = []
        self._last: Any = "<events>"
        self._at = self._cpu = 0.0

    def install(self) -> bool:
        """Swap the loop's ready queue for the timed one, starting with no turns kept; False
        (nothing changed) where the loop has none."""
        ready = getattr(self._loop, "_ready", None)
        if not isinstance(ready, deque):
            return False
        self.turns.clear()
        self.busy_turns.clear()
        self.dropped = self.busy_dropped = 0
        self._swap(ready, _TimedReady(ready, self))
        return True

    def remove(self) -> None:
        """Give the loop a plain ready queue back, with what is waiting in it."""
        ready = getattr(self._loop, "_ready", None)
        if isinstance(ready, _TimedReady):
            self._swap(ready, deque(ready))

    def _swap(self, old: deque[Any], new: deque[Any]) -> None:
        """Make ``new`` (a copy of ``old``) the loop's ready queue. Another thread's
        ``call_soon_threadsafe`` may append to ``old`` between the copy and the swap: those
        callbacks are moved over, after the copied ones and before any appended since."""
        copied = len(new)
        self._loop._ready = new  # type: ignore[attr-defined]
        for at, handle in enumerate(list(old)[copied:], start=copied):
            new.insert(at, handle)

    def polled(self) -> None:
        """The poll returned: a turn begins."""
        self._ran.clear()
        self._last = "<events>"
        self._at, self._cpu = time.perf_counter(), time.thread_time()

    def taken(self, handle: Any) -> None:
        """``handle`` is next: the one before it has finished."""
        at, cpu = time.perf_counter(), time.thread_time()
        self._ran.append((self._last, at - self._at, cpu - self._cpu))
        self._last, self._at, self._cpu = handle, at, cpu

    def ended(self, began: float, wall_s: float, cpu_s: float) -> None:
        """The turn that began at ``began`` ended (the loop polls again)."""
        if wall_s <= self.over_s:
            return
        self.taken("<next poll>")  # closes the last callback's span
        busy = cpu_s > self.over_s and len(self.busy_turns) < MAX_TURNS
        self.busy_dropped += cpu_s > self.over_s and not busy
        if len(self.turns) >= MAX_TURNS:
            self.dropped += 1
            if not busy:
                return
        ran = sorted(self._ran, key=lambda r: r[2], reverse=True)
        top = tuple((handle_name(h), wall, cpu) for h, wall, cpu in ran[:TOP])
        turn = LongTurn(began, wall_s, cpu_s, len(ran) - 1, top)
        if len(self.turns) < MAX_TURNS:
            self.turns.append(turn)
        if busy:
            self.busy_turns.append(turn)
