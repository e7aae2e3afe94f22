"""The graph: the public face of the engine; builds, rewires, removes and describes flows."""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor
from types import TracebackType
from typing import Any, TypeVar

from .clock import Clock, MonotonicClock
from .engine import Engine
from .errors import (
    CycleError,
    DataflowError,
    DuplicateNameError,
    FlowNotFoundError,
    FlowRemovedError,
    HasDependentsError,
)
from .flow import Flow, Kind, Source
from .stats import GraphStats
from .subscriptions import Subscription
from .topology import (
    EdgeInfo,
    NodeInfo,
    descendants,
    describe,
    path_between,
    rerank,
    to_dot,
    topological_order,
)
from .triggers import Trigger, on_any
from .values import NO_VALUE, Freezer

T = TypeVar("T")

FlowRef = Flow[Any] | str
"""A flow or its name."""


class Graph:
    """An asynchronous dataflow graph of immutable values.

    Build it with ``source`` and ``flow``; ``start()`` it inside the event loop (or use
    ``async with Graph() as graph``) to run periodic and pooled flows. Everything but
    ``Source.push_threadsafe`` must be called from the event-loop thread.
    """

    def __init__(
        self,
        *,
        clock: Clock | None = None,
        executor: Executor | None = None,
        max_workers: int = 2,
        rate_window_s: float = 1.0,
    ) -> None:
        """``executor`` runs pooled flows (default: a ThreadPoolExecutor of ``max_workers``
        created on first use and shut down by ``close``); ``rate_window_s`` is the sliding
        window of the reported rates."""
        if rate_window_s <= 0.0:
            raise DataflowError(f"rate_window_s must be > 0, got {rate_window_s}")
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        """Time for timestamps, rates and the scheduler."""
        self.freezer = Freezer()
        """Makes every value entering the graph immutable."""
        self.rate_window_s = rate_window_s
        self._flows: dict[str, Flow[Any]] = {}
        self._serials = itertools.count()
        self.engine = Engine(self.clock, self.freezer, executor, max_workers)
        """Runs the waves, the scheduler and the pool (used by flows, not by callers)."""

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        """Bind to the running loop: periodic flows start, queued pooled work is submitted."""
        engine = self.engine
        if engine.closed:
            raise DataflowError("the graph is closed; build a new one")
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError as err:
            raise DataflowError("Graph.start() must be called inside a running event loop") from err
        if engine.loop is not None:
            if engine.loop is not loop:
                raise DataflowError("the graph is already running in another event loop")
            return
        engine.start(loop)

    async def close(self) -> None:
        """Stop periodic flows and the pool; subscribers' iterators finish. Idempotent."""
        if self.engine.closed:
            return
        await self.engine.stop()
        for flow in self._flows.values():
            flow.end_subscriptions()

    async def __aenter__(self) -> Graph:
        self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @property
    def running(self) -> bool:
        """True between ``start()`` and ``close()``."""
        return self.engine.loop is not None and not self.engine.closed

    async def settle(self) -> None:
        """Wait until no pooled computation is running or queued (tests, orderly shutdown)."""
        await self.engine.pool.drain()

    # -- building -----------------------------------------------------------------------

    def source(self, name: str, initial: Any = NO_VALUE) -> Source[Any]:
        """A flow fed by ``push``: board telemetry, operator input. ``initial`` is optional."""
        self._check_thread()
        self._check_name(name)
        src: Source[Any] = Source(self, name, on_any, next(self._serials))
        if initial is not NO_VALUE:
            src.set_source_value(self.freezer(initial), self.clock.now())
        self._flows[name] = src
        return src

    def flow(
        self,
        fn: Callable[..., T],
        inputs: Sequence[FlowRef] = (),
        *,
        trigger: Trigger = on_any,
        kind: Kind = Kind.INLINE,
        name: str | None = None,
    ) -> Flow[T]:
        """A flow computing ``fn(*input_values)`` whenever ``trigger`` fires.

        ``inputs`` are what ``fn`` reads, in argument order; ``trigger`` says when it runs
        (``on_any``, ``on(a)``, ``every(period)``, ``predicate(test)``, combined with ``|``
        and ``&``). If the inputs already have values the flow computes at once. Returning
        ``NOTHING`` from ``fn`` keeps the previous value and notifies nobody.
        """
        self._check_thread()
        if kind is Kind.SOURCE:
            raise DataflowError("use Graph.source() for sources; flow() takes a function")
        if not callable(fn):
            raise DataflowError(f"flow() needs a callable, got {type(fn).__name__}")
        resolved = self._resolve_inputs(inputs)
        trigger.validate(resolved)
        if name is None:
            name = self._unique_name(getattr(fn, "__name__", "flow"))
        else:
            self._check_name(name)
        flow: Flow[T] = Flow(self, name, kind, fn, resolved, trigger, next(self._serials))
        for inp in _unique(resolved):
            inp.dependents.append(flow)
        self._flows[name] = flow
        self.engine.plans.clear()
        self.engine.scheduler.set_period(flow, trigger.period_s)
        self.engine.prime(flow)
        return flow

    def rewire(
        self, flow: FlowRef, inputs: Sequence[FlowRef], *, trigger: Trigger | None = None
    ) -> None:
        """Give ``flow`` new inputs (and optionally a new trigger) while the graph runs.

        Refused with ``CycleError`` if an input reads ``flow`` directly or indirectly; the
        graph is unchanged after any refusal.
        """
        self._check_thread()
        target = self._resolve(flow)
        if target.kind is Kind.SOURCE:
            raise DataflowError(f"{target.name!r} is a source: it has no inputs to rewire")
        resolved = self._resolve_inputs(inputs)
        for inp in resolved:
            chain = path_between(target, inp)
            if chain is not None:
                raise CycleError((*(f.name for f in chain), target.name))
        new_trigger = trigger if trigger is not None else target.trigger
        new_trigger.validate(resolved)
        for inp in _unique(target.inputs):
            inp.dependents.remove(target)
        target.wire(resolved, new_trigger)
        for inp in _unique(resolved):
            inp.dependents.append(target)
        rerank(topological_order([target, *descendants(target)]))
        target.pending = None  # a snapshot of the old inputs no longer fits the function
        self.engine.plans.clear()
        self.engine.scheduler.set_period(target, new_trigger.period_s)
        self.engine.prime(target)

    def remove(self, flow: FlowRef, *, cascade: bool = False) -> tuple[str, ...]:
        """Remove ``flow`` (and, with ``cascade=True``, every flow reading it); return names.

        Removed flows stop computing, leave the schedule, drop queued pooled work and end
        their subscriptions; their handles raise ``FlowRemovedError`` when read or pushed.
        """
        self._check_thread()
        target = self._resolve(flow)
        below = descendants(target)
        if below and not cascade:
            raise HasDependentsError(target.name, tuple(d.name for d in target.dependents))
        doomed = topological_order([target, *below])[::-1]  # readers before what they read
        for victim in doomed:
            for inp in _unique(victim.inputs):
                if victim in inp.dependents:
                    inp.dependents.remove(victim)
            self.engine.scheduler.discard(victim)
            victim.removed = True
            victim.watched = ()  # a wave already under way then skips it
            victim.pending = None
            victim.stale = False
            victim.end_subscriptions()
            del self._flows[victim.name]
        self.engine.plans.clear()
        return tuple(victim.name for victim in doomed)

    def subscribe(self, flow: FlowRef, callback: Callable[[Any], object]) -> Subscription[Any]:
        """Call ``callback(value)`` after each new value of ``flow``; ``close()`` to stop."""
        self._check_thread()
        sub: Subscription[Any] = Subscription(self._resolve(flow), callback)
        sub.flow.attach(sub)
        return sub

    # -- looking at it --------------------------------------------------------------------

    def __getitem__(self, name: str) -> Flow[Any]:
        try:
            return self._flows[name]
        except KeyError:
            known = ", ".join(sorted(self._flows)) or "none"
            raise FlowNotFoundError(f"no flow named {name!r} (flows: {known})") from None

    def __contains__(self, name: object) -> bool:
        return name in self._flows

    def __len__(self) -> int:
        return len(self._flows)

    def __iter__(self) -> Iterator[Flow[Any]]:
        return iter(self.topological_order())

    def topological_order(self) -> tuple[Flow[Any], ...]:
        """Every flow after its inputs; raises ``CycleError`` if that is impossible."""
        return topological_order(self._flows.values())

    def nodes(self) -> tuple[NodeInfo, ...]:
        """The flows, for drawing, in topological order."""
        return describe(self.topological_order())[0]

    def edges(self) -> tuple[EdgeInfo, ...]:
        """The input -> reader edges, for drawing."""
        return describe(self.topological_order())[1]

    def to_dot(self) -> str:
        """The graph as Graphviz text."""
        return to_dot(*describe(self.topological_order()))

    def stats(self) -> GraphStats:
        """A frozen snapshot of every flow's statistics, in topological order."""
        now = self.clock.now()
        window = self.rate_window_s
        return GraphStats(now, tuple(f.snapshot(now, window) for f in self.topological_order()))

    # -- the engine ---------------------------------------------------------------------

    def push(self, source: Source[T], value: T) -> None:
        """Same as ``source.push(value)``."""
        if source.graph is not self:
            raise DataflowError(f"source {source.name!r} belongs to another graph")
        self.engine.push(source, value)

    # -- internals ----------------------------------------------------------------------

    def _check_thread(self) -> None:
        self.engine.check_thread()

    def _check_name(self, name: str) -> None:
        if not isinstance(name, str) or not name:
            raise DataflowError(f"a flow name must be a non-empty string, got {name!r}")
        if name in self._flows:
            raise DuplicateNameError(f"a flow named {name!r} already exists in the graph")

    def _unique_name(self, base: str) -> str:
        base = "lambda" if base == "<lambda>" else base
        if base not in self._flows:
            return base
        return next(f"{base}#{n}" for n in itertools.count(2) if f"{base}#{n}" not in self._flows)

    def _resolve(self, ref: FlowRef) -> Flow[Any]:
        if isinstance(ref, str):
            return self[ref]
        if not isinstance(ref, Flow):
            raise DataflowError(f"expected a flow or a flow name, got {type(ref).__name__}")
        if ref.removed:
            raise FlowRemovedError(f"flow {ref.name!r} was removed from its graph")
        if ref.graph is not self:
            raise DataflowError(f"flow {ref.name!r} belongs to another graph")
        return ref

    def _resolve_inputs(self, inputs: Sequence[FlowRef]) -> tuple[Flow[Any], ...]:
        if isinstance(inputs, str | Flow):
            raise DataflowError("inputs must be a sequence of flows, e.g. inputs=[a, b]")
        return tuple(self._resolve(ref) for ref in inputs)


def _unique(flows: Sequence[Flow[Any]]) -> list[Flow[Any]]:
    """Flows in order without repeats (a flow may read the same input twice)."""
    out: list[Flow[Any]] = []
    for flow in flows:
        if not any(flow is seen for seen in out):
            out.append(flow)
    return out
