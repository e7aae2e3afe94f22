"""The wave engine: propagates each event through the flows it reaches, in order.

A *wave* is the synchronous propagation of one event (a push, a tick, a pooled result) through
the flows it reaches, in topological order: each flow runs at most once per wave, after all
of its inputs, so a diamond never sees half-updated inputs. Inline flows compute inside the
wave; lazy flows are only marked stale; pooled flows get their argument snapshot and run later.
Waves never nest: an event raised inside one (a subscriber pushing) waits for it to finish.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor
from functools import partial
from threading import get_ident
from time import perf_counter_ns
from typing import Any, TypeVar

from .clock import Clock, MonotonicClock
from .errors import DataflowError, FlowRemovedError, WrongThreadError
from .flow import Flow, Kind, Source
from .pool import Outcome, Pool
from .scheduler import Scheduler
from .topology import propagation_plan
from .values import ATOMS, NO_VALUE, NOTHING, Freezer

T = TypeVar("T")


class Engine:
    """Runs waves, the scheduler and the pool of one graph (the graph owns the structure)."""

    def __init__(
        self, clock: Clock, freezer: Freezer, executor: Executor | None, max_workers: int
    ) -> None:
        self.clock = clock
        # Bound once; the real clock skips its own method call (this runs once per event).
        self._now: Callable[[], float] = (
            time.monotonic if type(clock) is MonotonicClock else clock.now
        )
        self.freezer = freezer
        self.plans: dict[Flow[Any], tuple[Flow[Any], ...]] = {}
        """Per origin, the flows its waves may reach; cleared whenever the shape changes."""
        self.scheduler = Scheduler(clock, self.tick)
        self.pool = Pool(freezer, self._pooled_outcome, executor, max_workers)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.thread: int | None = None
        self.closed = False
        self._wave = 0
        self._busy = False
        self._deferred: deque[Callable[[], None]] = deque()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Bind to ``loop`` (running in this thread) and start the scheduler and the pool."""
        self.loop = loop
        self.thread = get_ident()
        self.pool.start(loop)
        self.scheduler.start()

    async def stop(self) -> None:
        """Stop the scheduler and the pool; pushes are refused from now on."""
        self.closed = True
        await self.scheduler.stop()
        self.pool.shutdown()

    def check_thread(self) -> None:
        """Refuse calls from a thread other than the loop's."""
        if self.thread is not None and get_ident() != self.thread:
            raise WrongThreadError("the graph can only be changed from its event-loop thread")

    def push(self, source: Source[T], value: T, *, frozen: bool = False) -> None:
        """Set ``source``'s value and propagate the wave (what ``Source.push`` calls)."""
        if self.thread is not None and get_ident() != self.thread:
            raise WrongThreadError(
                f"push to {source.name!r} from another thread; use push_threadsafe()"
            )
        if source.removed:
            raise FlowRemovedError(f"cannot push to removed source {source.name!r}")
        if self.closed:
            raise DataflowError(f"cannot push to {source.name!r}: the graph is closed")
        if not frozen and type(value) not in ATOMS:
            value = self.freezer(value)
        if self._busy:
            # Pushed from inside a wave (a subscriber reacting): finish this wave first.
            self._deferred.append(partial(self._apply_push, source, value))
            return
        self._busy = True
        try:
            self._apply_push(source, value)
            while self._deferred:
                self._deferred.popleft()()
        finally:
            self._busy = False

    def _apply_push(self, source: Source[Any], value: Any) -> None:
        if source.removed:
            return
        now = self._now()
        self._wave += 1
        wave = self._wave
        # Flow.set_source_value, inlined: this runs once per telemetry datagram.
        source.held = value
        source.version += 1
        stats = source.stats
        stats.runs += 1
        stats.stamps.append(now)
        source.wave = wave
        if source.subscribers:
            source.publish(value)
        if source.dependents:
            self.propagate(source, wave, now)

    def propagate(self, origin: Flow[Any], wave: int, now: float) -> None:
        """Run the wave ``wave`` started by ``origin`` through every flow it reaches."""
        plan = self.plans.get(origin)
        if plan is None:
            plan = self.plans[origin] = propagation_plan(origin)
        freezer = self.freezer
        for flow in plan:
            for inp in flow.watched:
                if inp.wave == wave:
                    break
            else:
                continue
            fn = flow.fn
            if not flow.fast or fn is None:
                self._fire(flow, wave, now)
                continue
            # Inline flow, simple trigger, eager inputs: Flow.gather and Flow.compute inlined,
            # because this loop is the whole latency budget of a chain of light flows.
            inputs = flow.inputs
            if not flow.ready:
                ready_args = flow.gather()
                if ready_args is None:
                    continue
                args = ready_args
            elif len(inputs) == 1:
                args = (inputs[0].held,)
            else:
                args = tuple([inp.held for inp in inputs])
            start = perf_counter_ns()
            try:
                out = fn(*args)
                if type(out) not in ATOMS:
                    out = freezer(out)
            except Exception as exc:
                flow.fail(exc, now, perf_counter_ns() - start)
                continue
            stats = flow.stats
            stats.durations_ns.append(perf_counter_ns() - start)
            stats.stamps.append(now)
            stats.runs += 1
            flow.fault = None
            if out is NOTHING:
                continue
            flow.held = out
            flow.version += 1
            flow.wave = wave
            if flow.subscribers:
                flow.publish(out)

    def _fire(self, flow: Flow[Any], wave: int, now: float) -> None:
        kind = flow.kind
        if kind is Kind.LAZY and flow.simple:
            self._invalidate(flow, wave)
            return
        args = flow.gather()
        if args is None:
            return
        if not flow.simple:
            try:
                fires = flow.trigger.fires(flow.inputs, lambda f: f.wave == wave, args)
            except Exception as exc:
                flow.fail(exc, now, 0)
                return
            if not fires:
                return
        if kind is Kind.INLINE:
            if flow.compute(args, now):
                flow.wave = wave
        elif kind is Kind.POOLED:
            self.pool.request(flow, args)
        else:
            self._invalidate(flow, wave)

    def _invalidate(self, flow: Flow[Any], wave: int) -> None:
        if flow.owed:
            flow.stats.skips += 1  # the value it owed for the previous inputs is never computed
        flow.stale = True
        flow.owed = all(inp.held is not NO_VALUE or inp.stale for inp in flow.inputs)
        flow.wave = wave

    def exclusive(self, action: Callable[..., None], *args: Any) -> None:
        """Run ``action`` as its own wave, after the current one if a wave is under way."""
        if self._busy:
            self._deferred.append(partial(action, *args))
            return
        self._busy = True
        try:
            action(*args)
            while self._deferred:
                self._deferred.popleft()()
        finally:
            self._busy = False

    def tick(self, flow: Flow[Any]) -> None:
        """The scheduler's callback: a periodic flow's deadline has come."""
        if not flow.removed:
            self.exclusive(self._run_from, flow, False)

    def prime(self, flow: Flow[Any]) -> None:
        """First computation of a flow just added or rewired, if its inputs allow it."""
        # A flow only fired by the clock waits for its first tick; others compute at once.
        if flow.watched or not (flow.inputs or flow.trigger.period_s is not None):
            self.exclusive(self._run_from, flow, True)

    def _run_from(self, flow: Flow[Any], priming: bool) -> None:
        """A wave started by ``flow`` itself: a tick, or its first computation."""
        if flow.removed:
            return
        now = self._now()
        self._wave += 1
        wave = self._wave
        if flow.kind is Kind.LAZY:
            if priming:
                flow.stale = True
                flow.wave = wave
            else:
                self._invalidate(flow, wave)
            self.propagate(flow, wave, now)
            return
        args = flow.gather()
        if args is None:
            return
        if priming and not flow.simple:
            try:
                if not flow.trigger.fires(flow.inputs, lambda _: True, args):
                    return
            except Exception as exc:
                flow.fail(exc, now, 0)
                return
        if flow.kind is Kind.POOLED:
            self.pool.request(flow, args)
        elif flow.compute(args, now):
            flow.wave = wave
            self.propagate(flow, wave, now)

    def _pooled_outcome(self, flow: Flow[Any], outcome: Outcome) -> None:
        self.exclusive(self._apply_outcome, flow, outcome)

    def _apply_outcome(self, flow: Flow[Any], outcome: Outcome) -> None:
        if flow.removed:
            return
        value, error, duration_ns = outcome
        now = self._now()
        if error is not None:
            flow.fail(error, now, duration_ns)
            return
        flow.stats.record_run(now, duration_ns)
        if flow.accept(value):
            self._wave += 1
            flow.wave = self._wave
            self.propagate(flow, self._wave, now)

    def call_soon_threadsafe(self, callback: Callable[[], None]) -> None:
        """Run ``callback`` in the loop thread soon; for hand-overs from other threads."""
        loop = self.loop
        if loop is None or self.closed:
            raise DataflowError("push_threadsafe() needs a started, open graph (graph.start())")
        try:
            loop.call_soon_threadsafe(callback)
        except RuntimeError as err:  # the loop was closed under us
            raise DataflowError("push_threadsafe(): the graph's event loop is closed") from err
