"""Pooled execution: expensive flows run in a thread pool on their trigger-time arguments.

Each pooled flow has at most one computation in flight. Arguments that arrive while it runs
wait in a one-slot queue; a newer snapshot replaces an older one (latest wins, counted as a
skip). Results come back to the event-loop thread, which stores and propagates them.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from functools import partial
from time import perf_counter_ns
from typing import Any

from .flow import Flow
from .values import NO_VALUE, NOTHING, Freezer

Outcome = tuple[Any, BaseException | None, int]
"""(frozen result or NO_VALUE, exception or None, compute time in ns)."""


def _work(fn: Callable[..., Any], args: tuple[Any, ...], freezer: Freezer) -> Outcome:
    """Runs in a worker thread; freezing here keeps array copies off the loop thread."""
    start = perf_counter_ns()
    try:
        out = fn(*args)
        if out is not NOTHING:
            out = freezer(out)
    except Exception as exc:
        return NO_VALUE, exc, perf_counter_ns() - start
    return out, None, perf_counter_ns() - start


class Pool:
    """Dispatches pooled flows to an executor and hands outcomes back to the graph."""

    __slots__ = (
        "_executor",
        "_freezer",
        "_in_flight",
        "_loop",
        "_max_workers",
        "_on_outcome",
        "_owns_executor",
        "_waiting",
    )

    def __init__(
        self,
        freezer: Freezer,
        on_outcome: Callable[[Flow[Any], Outcome], None],
        executor: Executor | None,
        max_workers: int,
    ) -> None:
        self._freezer = freezer
        self._on_outcome = on_outcome
        self._executor = executor
        self._owns_executor = executor is None
        self._max_workers = max_workers
        self._loop: asyncio.AbstractEventLoop | None = None
        self._in_flight: set[asyncio.Future[Outcome]] = set()
        self._waiting: list[Flow[Any]] = []

    def request(self, flow: Flow[Any], args: tuple[Any, ...]) -> None:
        """Run ``flow`` on ``args`` now, or queue them if it is busy (or the loop not started)."""
        if flow.in_flight or self._loop is None:
            if flow.pending is not None:
                flow.stats.skips += 1
            elif self._loop is None:
                self._waiting.append(flow)
            flow.pending = args
            return
        self._submit(flow, args)

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Bind to the running loop and submit what was requested before it started."""
        self._loop = loop
        waiting, self._waiting = self._waiting, []
        for flow in waiting:
            args, flow.pending = flow.pending, None
            if args is not None and not flow.removed and not flow.in_flight:
                self._submit(flow, args)

    def _submit(self, flow: Flow[Any], args: tuple[Any, ...]) -> None:
        loop = self._loop
        if loop is None or flow.fn is None:
            return
        if self._executor is None:
            self._executor = ThreadPoolExecutor(self._max_workers, thread_name_prefix="dataflow")
        flow.in_flight = True
        future = loop.run_in_executor(self._executor, _work, flow.fn, args, self._freezer)
        self._in_flight.add(future)
        future.add_done_callback(partial(self._done, flow))

    def _done(self, flow: Flow[Any], future: asyncio.Future[Outcome]) -> None:
        self._in_flight.discard(future)
        flow.in_flight = False
        if future.cancelled() or flow.removed:
            return
        error = future.exception()
        outcome: Outcome = (NO_VALUE, error, 0) if error is not None else future.result()
        # Keep the worker busy first, then propagate: the next snapshot is already waiting.
        args, flow.pending = flow.pending, None
        if args is not None:
            self._submit(flow, args)
        self._on_outcome(flow, outcome)

    async def drain(self) -> None:
        """Wait until no pooled computation is in flight or queued."""
        while self._in_flight:
            await asyncio.wait(set(self._in_flight))
            # Done callbacks are scheduled with call_soon; let them run (they may resubmit).
            await asyncio.sleep(0)

    def shutdown(self) -> None:
        """Drop queued work and stop an executor the pool created."""
        self._loop = None
        for future in self._in_flight:
            future.cancel()
        self._in_flight.clear()
        if self._owns_executor and self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
