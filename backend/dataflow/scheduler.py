"""Periodic triggering with drift compensation: one task per periodic flow."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any

from .clock import Clock
from .flow import Flow

_log = logging.getLogger(__name__)


class Scheduler:
    """Runs ``tick(flow)`` every period on absolute deadlines.

    The next deadline is the previous deadline plus the period, not "now plus the period":
    the time a callback takes does not accumulate, so the mean period over a run equals the
    nominal one. A tick that ends after the next deadline is an overrun: deadlines already
    passed are skipped (counted as skips, latest wins) and the next runs at once, keeping
    the original phase.
    """

    __slots__ = ("_clock", "_periods", "_running", "_tasks", "_tick")

    def __init__(self, clock: Clock, tick: Callable[[Flow[Any]], None]) -> None:
        self._clock = clock
        self._tick = tick
        self._periods: dict[Flow[Any], float] = {}
        self._tasks: dict[Flow[Any], asyncio.Task[None]] = {}
        self._running = False

    def set_period(self, flow: Flow[Any], period_s: float | None) -> None:
        """Schedule ``flow`` every ``period_s`` seconds, or unschedule it with None."""
        if self._periods.get(flow) == period_s:
            return
        self.discard(flow)
        if period_s is not None:
            self._periods[flow] = period_s
            if self._running:
                self._spawn(flow, period_s)

    def discard(self, flow: Flow[Any]) -> None:
        """Stop scheduling ``flow``."""
        self._periods.pop(flow, None)
        task = self._tasks.pop(flow, None)
        if task is not None:
            task.cancel()

    def start(self) -> None:
        """Start the tasks of every scheduled flow (inside the running loop)."""
        self._running = True
        for flow, period in self._periods.items():
            if flow not in self._tasks:
                self._spawn(flow, period)

    async def stop(self) -> None:
        """Cancel every task and wait for them to finish."""
        self._running = False
        tasks = list(self._tasks.values())
        self._tasks.clear()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    def _spawn(self, flow: Flow[Any], period: float) -> None:
        self._tasks[flow] = asyncio.get_running_loop().create_task(
            self._run(flow, period), name=f"dataflow every({period:g}) {flow.name}"
        )

    async def _run(self, flow: Flow[Any], period: float) -> None:
        clock = self._clock
        origin = clock.now()
        # Deadlines are origin + k * period, so rounding does not accumulate over a long run.
        k = 1
        while True:
            await clock.sleep_until(origin + k * period)
            try:
                self._tick(flow)
            except Exception:
                # Flow errors are contained by the flow; this would be an engine bug. Keep
                # ticking so that one bad tick does not silently stop a periodic flow.
                _log.exception("periodic tick of flow %r failed", flow.name)
            k += 1
            late_s = clock.now() - (origin + k * period)
            if late_s > 0.0:
                flow.stats.overruns += 1
                missed = math.floor(late_s / period)
                flow.stats.skips += missed
                k += missed
                # The next deadline has passed, so sleep_until will not yield: yield here so
                # a flow that always overruns cannot starve the loop.
                await asyncio.sleep(0)
