"""Flows: named holders of one immutable value at a time, and the sources that feed them.

A flow is a pure function of its inputs. It holds its latest value (``flow.value``) and a
version that counts the values it produced. The graph decides when it runs; the flow knows how
to gather its arguments, run its function with the exception contained, and tell subscribers.
"""

from __future__ import annotations

import enum
import logging
import threading
from collections.abc import Callable
from time import perf_counter_ns
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from .errors import FlowRemovedError, NoValueError
from .stats import FlowFault, FlowStats, StatsRecorder
from .subscriptions import Subscription, Updates
from .triggers import Trigger
from .values import ATOMS, NO_VALUE, NOTHING

if TYPE_CHECKING:
    from .graph import Graph

T = TypeVar("T")

_log = logging.getLogger(__name__)


class Kind(enum.Enum):
    """How a flow executes."""

    SOURCE = "source"
    """Fed from outside with ``push``; no function."""
    INLINE = "inline"
    """Runs synchronously in the task that propagates its inputs (lowest latency)."""
    POOLED = "pooled"
    """Runs in the graph's worker pool on the argument snapshot taken when it triggered."""
    LAZY = "lazy"
    """Runs only when read, on the latest inputs; cached until an input changes."""


class Flow(Generic[T]):
    """A node of the graph: created by ``Graph.flow`` or ``Graph.source``, never directly.

    For readers: ``name``, ``kind``, ``value`` (``value_or``, ``has_value``), ``version``,
    ``fault``, ``inputs``, ``dependents``, ``trigger``, ``updates()`` and ``snapshot()``.
    The other attributes are the engine's scheduling state, public only so that the hot
    path in ``engine.py`` reads plain slots instead of calling methods.
    """

    __slots__ = (
        "_freezer",
        "_graph",
        "dependents",
        "eager_inputs",
        "fast",
        "fault",
        "fn",
        "held",
        "in_flight",
        "inputs",
        "kind",
        "name",
        "owed",
        "pending",
        "rank",
        "ready",
        "removed",
        "serial",
        "simple",
        "stale",
        "stats",
        "subscribers",
        "trigger",
        "version",
        "watched",
        "wave",
    )

    def __init__(
        self,
        graph: Graph,
        name: str,
        kind: Kind,
        fn: Callable[..., Any] | None,
        inputs: tuple[Flow[Any], ...],
        trigger: Trigger,
        serial: int,
    ) -> None:
        self._graph = graph
        self._freezer = graph.freezer
        self.name = name
        self.kind = kind
        self.fn = fn
        self.serial = serial
        self.held: Any = NO_VALUE
        """The value slot itself (NO_VALUE before the first); reading it never refreshes."""
        self.version = 0
        self.fault: FlowFault | None = None
        self.stats = StatsRecorder()
        self.dependents: list[Flow[Any]] = []
        self.subscribers: tuple[Subscription[Any], ...] = ()
        """Replaced, never mutated, so publishing iterates without copying."""
        self.removed = False
        # Scheduling state, owned by the graph (set by ``wire``):
        self.inputs: tuple[Flow[Any], ...] = ()
        self.trigger = trigger
        self.watched: tuple[Flow[Any], ...] = ()
        self.simple = True
        self.eager_inputs = True
        self.fast = False
        self.ready = False
        self.rank = 0
        self.wave = 0
        self.stale = kind is Kind.LAZY
        self.owed = False  # lazy: inputs changed since the last computation and are complete
        self.in_flight = False
        self.pending: tuple[Any, ...] | None = None
        self.wire(inputs, trigger)

    def wire(self, inputs: tuple[Flow[Any], ...], trigger: Trigger) -> None:
        """Set inputs and trigger and precompute what the hot path needs to decide quickly."""
        self.inputs = inputs
        self.trigger = trigger
        self.watched = trigger.watched(inputs)
        self.simple = trigger.simple
        self.eager_inputs = all(inp.kind is not Kind.LAZY for inp in inputs)
        # The common case gets the engine's shortest path: compute now on the inputs' values.
        self.fast = self.kind is Kind.INLINE and self.simple and self.eager_inputs
        self.ready = False
        self.rank = 1 + max((inp.rank for inp in inputs), default=-1)

    @property
    def graph(self) -> Graph:
        """The graph the flow belongs to."""
        return self._graph

    # -- reading ------------------------------------------------------------------------

    @property
    def value(self) -> T:
        """The current value; a lazy flow computes it now if an input changed since."""
        if self.removed:
            raise FlowRemovedError(f"flow {self.name!r} was removed from its graph")
        value: T = self.current()
        if value is NO_VALUE:
            raise NoValueError(f"flow {self.name!r} has no value yet")
        return value

    def value_or(self, default: T) -> T:
        """The current value, or ``default`` before the first one."""
        value: T = self.current()
        return default if value is NO_VALUE else value

    @property
    def has_value(self) -> bool:
        """True once the flow produced a value (a stale lazy flow counts if it has one)."""
        return self.held is not NO_VALUE

    @property
    def faulted(self) -> bool:
        """True while the last computation raised."""
        return self.fault is not None

    def current(self) -> Any:
        """The value or ``NO_VALUE``, refreshing a stale lazy flow first (loop thread only)."""
        if self.stale:
            self._refresh()
        return self.held

    def gather(self) -> tuple[Any, ...] | None:
        """The argument tuple from the inputs' values, or None while one has no value."""
        if self.eager_inputs:
            inputs = self.inputs
            if not self.ready:
                # Eager values never go back to NO_VALUE, so readiness is checked once.
                if any(inp.held is NO_VALUE for inp in inputs):
                    return None
                self.ready = True
            if len(inputs) == 1:
                return (inputs[0].held,)
            return tuple([inp.held for inp in inputs])
        args = []
        for inp in self.inputs:
            value = inp.current()
            if value is NO_VALUE:
                return None
            args.append(value)
        return tuple(args)

    # -- computing ----------------------------------------------------------------------

    def compute(self, args: tuple[Any, ...], now: float) -> bool:
        """Run the function on ``args`` with its exceptions contained; True if a value came."""
        fn = self.fn
        if fn is None:  # a source has nothing to compute
            return False
        # Engine.propagate inlines a copy of this for plain inline flows; keep the two in step.
        # Statistics are updated in place and the freezer is skipped for plain scalars (and
        # for NOTHING, also an atom): this runs once per flow per event.
        start = perf_counter_ns()
        try:
            out = fn(*args)
            if type(out) not in ATOMS:
                out = self._freezer(out)
        except Exception as exc:
            self.fail(exc, now, perf_counter_ns() - start)
            return False
        stats = self.stats
        stats.durations_ns.append(perf_counter_ns() - start)
        stats.stamps.append(now)
        stats.runs += 1
        self.fault = None
        if out is NOTHING:
            return False
        self.held = out
        self.version += 1
        if self.subscribers:
            self.publish(out)
        return True

    def accept(self, out: Any) -> bool:
        """Take a successful result (already frozen): clears the fault, stores, notifies."""
        self.fault = None
        if out is NOTHING:
            return False
        self.held = out
        self.version += 1
        if self.subscribers:
            self.publish(out)
        return True

    def fail(self, exc: BaseException, now: float, duration_ns: int) -> None:
        """Mark the flow faulted by ``exc``; its last good value stays readable."""
        fault = FlowFault.from_exception(exc, now, self.stats.last_error)
        if self.fault is None:
            # Log the transition into the fault only: a flow failing at 1 kHz must not flood.
            _log.warning("flow %r faulted: %s", self.name, fault, exc_info=exc)
        self.fault = fault
        self.stats.record_error(fault, duration_ns)

    def _refresh(self) -> None:
        args = self.gather()
        if args is None:
            return
        # Cleared before computing: a failure is not retried until an input changes again.
        self.stale = False
        self.owed = False
        self.compute(args, self._graph.clock.now())

    def set_source_value(self, value: Any, now: float) -> None:
        """Store a pushed value (already frozen) and notify subscribers."""
        self.held = value
        self.version += 1
        self.stats.record_push(now)
        if self.subscribers:
            self.publish(value)

    # -- subscribers --------------------------------------------------------------------

    def publish(self, value: Any) -> None:
        """Call every subscriber with ``value``; a failing subscriber is counted, not fatal."""
        for sub in self.subscribers:
            try:
                sub.deliver(value)
            except Exception as exc:
                self.stats.subscriber_errors += 1
                sub.failed(exc, self._graph.clock.now())

    def attach(self, sub: Subscription[Any]) -> None:
        """Add a subscriber (copy on write: publishing iterates without copying)."""
        if self.removed:
            raise FlowRemovedError(f"cannot subscribe to removed flow {self.name!r}")
        self.subscribers = (*self.subscribers, sub)

    def detach(self, sub: Subscription[Any]) -> None:
        """Remove a subscriber if present."""
        self.subscribers = tuple(s for s in self.subscribers if s is not sub)

    def end_subscriptions(self) -> None:
        """Tell every subscriber the flow is gone (async iterators then finish)."""
        subs, self.subscribers = self.subscribers, ()
        for sub in subs:
            sub.end()

    def updates(self, maxsize: int = 1, *, include_current: bool = False) -> Updates[T]:
        """An async iterator of new values through a bounded latest-wins queue.

        When the consumer falls behind, the oldest queued values are dropped and counted
        (``Updates.drops`` and the flow's ``drops``). Use ``async with`` (or ``close()``) to
        detach it; it finishes by itself when the flow is removed.
        """
        updates: Updates[T] = Updates(self, maxsize)
        self.attach(updates)
        if include_current and self.held is not NO_VALUE:
            updates.deliver(self.held)
        return updates

    def snapshot(self, now: float, rate_window_s: float) -> FlowStats:
        """The flow's statistics as a frozen value."""
        stats = self.stats
        p50, p99 = stats.compute_percentiles_us()
        return FlowStats(
            name=self.name,
            kind=self.kind.value,
            trigger="push" if self.kind is Kind.SOURCE else self.trigger.describe(),
            version=self.version,
            runs=stats.runs,
            skips=stats.skips,
            errors=stats.errors,
            overruns=stats.overruns,
            drops=stats.drops,
            subscriber_errors=stats.subscriber_errors,
            rate_hz=stats.rate_hz(now, rate_window_s),
            compute_p50_us=p50,
            compute_p99_us=p99,
            fault=self.fault,
            last_error=stats.last_error,
        )

    def __repr__(self) -> str:
        state = "removed" if self.removed else ("faulted" if self.fault else "ok")
        return f"<{type(self).__name__} {self.name!r} {self.kind.value} v{self.version} {state}>"


class Source(Flow[T]):
    """A flow fed from outside (board telemetry, operator input) with ``push``."""

    __slots__ = ("_engine", "_inbox", "_inbox_lock", "_inbox_skips")

    def __init__(self, graph: Graph, name: str, trigger: Trigger, serial: int) -> None:
        super().__init__(graph, name, Kind.SOURCE, None, (), trigger, serial)
        self._engine = graph.engine
        self._inbox: Any = NO_VALUE
        self._inbox_skips = 0
        self._inbox_lock = threading.Lock()

    def push(self, value: T) -> None:
        """Set a new value and propagate it now, synchronously (event-loop thread only)."""
        self._engine.push(self, value)

    def push_threadsafe(self, value: T) -> None:
        """Hand a value over from any thread; the loop applies the latest one (latest wins).

        Values pushed faster than the loop takes them replace each other in a one-slot inbox;
        each replaced value counts as a skip. Freezing happens here, off the loop thread.
        """
        frozen = self._graph.freezer(value)
        with self._inbox_lock:
            was_empty = self._inbox is NO_VALUE
            if not was_empty:
                self._inbox_skips += 1
            self._inbox = frozen
        if was_empty:
            try:
                self._graph.engine.call_soon_threadsafe(self._take_inbox)
            except Exception:
                with self._inbox_lock:  # nobody will take it: leave the inbox usable
                    self._inbox = NO_VALUE
                raise

    def _take_inbox(self) -> None:
        with self._inbox_lock:
            value, self._inbox = self._inbox, NO_VALUE
            skips, self._inbox_skips = self._inbox_skips, 0
        self.stats.skips += skips
        # A value handed over just before close or removal has nowhere to go: drop it.
        if value is not NO_VALUE and not self.removed and not self._engine.closed:
            self._graph.engine.push(self, value, frozen=True)
