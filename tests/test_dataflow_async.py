"""Dataflow engine in the event loop: periodic scheduling, the worker pool, thread handover,
async subscribers and changes to a running graph.

Periodic behaviour is tested on a ManualClock (exact), plus one real-clock run with a
tolerance far wider than the machine's noise but far narrower than an uncompensated drift.
Pooled flows are paced with threading.Event gates, never with sleeps.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import pytest

from backend.dataflow import (
    DataflowError,
    Flow,
    FlowRemovedError,
    Graph,
    Kind,
    ManualClock,
    WrongThreadError,
    every,
    on,
)


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


def collect(graph: Graph, flow: Flow[Any]) -> list[Any]:
    seen: list[Any] = []
    graph.subscribe(flow, seen.append)
    return seen


# -- periodic flows ----------------------------------------------------------------------------


async def test_periodic_deadlines_do_not_drift_with_compute_time(clock: ManualClock) -> None:
    graph = Graph(clock=clock)
    ticks: list[float] = []

    def work() -> int:
        ticks.append(clock.now())
        clock.spend(0.004)  # each tick takes 40 % of its period
        return len(ticks)

    flow = graph.flow(work, inputs=[], trigger=every(0.01), name="work")
    async with graph:
        await clock.advance(1.0005)
    # "sleep a period after the work" would tick every 14 ms: 71 ticks, not 100.
    assert len(ticks) == 100
    assert (ticks[-1] - ticks[0]) / (len(ticks) - 1) == pytest.approx(0.01, rel=1e-9)
    assert ticks[0] == pytest.approx(0.01)
    assert flow.stats.overruns == 0
    assert flow.value == 100


async def test_an_overrun_is_counted_and_the_phase_is_kept(clock: ManualClock) -> None:
    graph = Graph(clock=clock)
    ticks: list[float] = []

    def work() -> None:
        ticks.append(round(clock.now(), 9))
        if len(ticks) == 3:
            clock.spend(0.025)  # one tick takes 2.5 periods

    flow = graph.flow(work, inputs=[], trigger=every(0.01), name="work")
    async with graph:
        await clock.advance(0.1005)
    # 0.04 is missed (skipped), 0.05 runs late at 0.055, then back on the 10 ms grid.
    assert ticks == [0.01, 0.02, 0.03, 0.055, 0.06, 0.07, 0.08, 0.09, 0.1]
    assert flow.stats.overruns == 1
    assert flow.stats.skips == 1


async def test_a_faulting_periodic_flow_leaves_its_siblings_rates_alone(
    clock: ManualClock,
) -> None:
    graph = Graph(clock=clock)
    tele = graph.flow(lambda: 1.0, inputs=[], trigger=every(0.01), name="tele")
    graph.flow(lambda: 1 / 0, inputs=[], trigger=every(0.01), name="broken")
    graph.flow(lambda v: v * 2, inputs=[tele], name="derived")
    async with graph:
        await clock.advance(1.0005)
        snap = graph.stats()
    assert snap["tele"].runs == 100 and snap["tele"].errors == 0
    assert snap["tele"].rate_hz == pytest.approx(100.0)
    assert snap["derived"].runs == 100
    assert snap["broken"].errors == 100
    assert snap["broken"].rate_hz == pytest.approx(100.0)
    assert snap.faulted == ("broken",)


async def test_every_combines_with_change_triggers(clock: ManualClock) -> None:
    graph = Graph(clock=clock)
    src = graph.source("a", initial=0)
    flow = graph.flow(lambda v: v, inputs=[src], trigger=on(src) | every(0.1), name="f")
    assert flow.stats.runs == 1  # computed when added
    async with graph:
        await clock.advance(0.3005)  # three ticks
        src.push(1)  # and one change
    assert flow.stats.runs == 5


async def test_the_real_clock_keeps_the_mean_period() -> None:
    graph = Graph()
    ticks: list[tuple[float, int]] = []
    period = 0.01

    def work() -> None:
        ticks.append((time.monotonic(), flow.stats.skips))
        time.sleep(0.4 * period)  # blocks the loop, like a heavy inline computation

    flow = graph.flow(work, inputs=[], trigger=every(period), name="work")
    async with graph:
        await asyncio.sleep(0.3)
    (t_first, skips_first), (t_last, skips_last) = ticks[0], ticks[-1]
    intervals = len(ticks) - 1 + (skips_last - skips_first)  # skipped ticks are intervals too
    # Without drift compensation the mean would be >= 14 ms; noise is well under 25 %.
    assert (t_last - t_first) / intervals == pytest.approx(period, rel=0.25)


# -- pooled flows --------------------------------------------------------------------------------


async def test_pooled_flows_use_trigger_time_snapshots_and_latest_wins() -> None:
    graph = Graph(max_workers=1)
    a = graph.source("a")
    b = graph.source("b", initial=10)
    started = threading.Event()
    gate = threading.Event()
    calls: list[tuple[int, int]] = []
    threads: set[int] = set()

    def slow(x: int, y: int) -> int:
        threads.add(threading.get_ident())
        started.set()
        gate.wait(5.0)
        calls.append((x, y))
        return x + y

    pooled = graph.flow(slow, inputs=[a, b], trigger=on(a), kind=Kind.POOLED, name="slow")
    after = graph.flow(lambda v: v * 2, inputs=[pooled], name="after")
    seen = collect(graph, pooled)
    async with graph:
        a.push(1)  # snapshot (1, 10) goes to the worker
        await asyncio.to_thread(started.wait, 5.0)
        b.push(20)
        a.push(2)  # queued as (2, 20)
        a.push(3)  # replaces it: (3, 20), one skip
        b.push(30)  # after the snapshot was taken: not seen by it
        gate.set()
        await graph.settle()
        assert calls == [(1, 10), (3, 20)]
        assert seen == [11, 23]
        assert after.value == 46
        assert pooled.stats.skips == 1 and pooled.stats.runs == 2
        assert threading.get_ident() not in threads
        assert graph.stats()["slow"].compute_p50_us > 0.0


async def test_pooled_work_requested_before_start_runs_after_it() -> None:
    graph = Graph()
    src = graph.source("a", initial=3)
    pooled = graph.flow(lambda v: v * v, inputs=[src], kind=Kind.POOLED, name="sq")
    assert not pooled.has_value
    async with graph:
        await graph.settle()
        assert pooled.value == 9


async def test_a_pooled_exception_is_contained() -> None:
    graph = Graph()
    src = graph.source("a")
    bad = graph.flow(lambda v: 1 / v, inputs=[src], kind=Kind.POOLED, name="bad")
    good = graph.flow(lambda v: v + 1, inputs=[src], name="good")
    async with graph:
        src.push(0)
        await graph.settle()
        assert bad.fault is not None and bad.fault.type_name == "ZeroDivisionError"
        assert good.value == 1
        src.push(2)
        await graph.settle()
        assert bad.value == 0.5 and bad.fault is None


async def test_a_removed_pooled_flow_drops_its_result() -> None:
    graph = Graph()
    src = graph.source("a")
    gate = threading.Event()
    pooled = graph.flow(
        lambda v: gate.wait(5.0) and v, inputs=[src], kind=Kind.POOLED, name="pooled"
    )
    seen = collect(graph, pooled)
    async with graph:
        src.push(1)
        graph.remove(pooled)
        gate.set()
        await graph.settle()
    assert seen == [] and pooled.version == 0


# -- sources fed from other threads ---------------------------------------------------------------


async def test_push_threadsafe_hands_over_the_latest_value() -> None:
    graph = Graph()
    src = graph.source("a")
    seen = collect(graph, src)
    async with graph:
        for v in range(5):
            src.push_threadsafe(v)  # no loop iteration in between: one slot, latest wins
        await asyncio.sleep(0)
        assert seen == [4]
        assert src.stats.skips == 4

        def producer() -> None:
            for v in range(1000):
                src.push_threadsafe(v)

        await asyncio.to_thread(producer)
        for _ in range(3):
            await asyncio.sleep(0)
        assert src.value == 999
        assert src.stats.runs + src.stats.skips == 1005


async def test_push_from_another_thread_is_refused() -> None:
    graph = Graph()
    src = graph.source("a")
    with pytest.raises(DataflowError, match="started"):
        src.push_threadsafe(1)
    async with graph:
        with pytest.raises(WrongThreadError, match="push_threadsafe"):
            await asyncio.to_thread(src.push, 1)
    with pytest.raises(DataflowError, match="closed"):
        src.push(1)


def test_start_needs_a_running_loop() -> None:
    with pytest.raises(DataflowError, match="running event loop"):
        Graph().start()


# -- async subscribers ---------------------------------------------------------------------------


async def test_updates_is_a_bounded_latest_wins_queue() -> None:
    graph = Graph()
    src = graph.source("a", initial=0)
    async with graph:
        updates = src.updates(maxsize=2)
        for v in range(1, 6):
            src.push(v)
        assert updates.drops == 3
        assert [await anext(updates), await anext(updates)] == [4, 5]
        assert graph.stats()["a"].drops == 3
        with_current = src.updates(include_current=True)
        assert await anext(with_current) == 5
        with_current.close()


async def test_updates_iteration_ends_when_the_flow_is_removed() -> None:
    graph = Graph()
    src = graph.source("a")
    scope = graph.flow(lambda v: v * 10, inputs=[src], name="scope")
    got: list[int] = []

    async def consume() -> None:
        async with scope.updates(maxsize=8) as values:
            async for value in values:
                got.append(value)

    async with graph:
        task = asyncio.create_task(consume())
        await asyncio.sleep(0)
        src.push(1)
        src.push(2)
        await asyncio.sleep(0)
        graph.remove(scope)
        await asyncio.wait_for(task, 1.0)
    assert got == [10, 20]
    with pytest.raises(FlowRemovedError):
        scope.updates()


async def test_closing_the_graph_ends_every_iterator() -> None:
    graph = Graph()
    src = graph.source("a")
    updates = src.updates()
    await graph.close()
    with pytest.raises(StopAsyncIteration):
        await anext(updates)


async def test_a_closed_subscription_gets_nothing_more() -> None:
    graph = Graph()
    src = graph.source("a")
    seen: list[int] = []
    sub = graph.subscribe(src, seen.append)
    src.push(1)
    sub.close()
    src.push(2)
    assert seen == [1]


# -- a running graph changes ----------------------------------------------------------------------


async def test_flows_are_added_and_removed_while_the_graph_runs(clock: ManualClock) -> None:
    graph = Graph(clock=clock)
    count = iter(range(1, 10_000))
    tele = graph.flow(lambda: next(count), inputs=[], trigger=every(0.01), name="tele")
    async with graph:
        await clock.advance(0.1005)
        assert tele.value == 10
        channel = graph.flow(lambda v: v * 2, inputs=[tele], name="channel")
        assert channel.value == 20  # computed at once from the current value
        values = channel.updates(maxsize=100)
        await clock.advance(0.1)
        assert channel.value == 40
        graph.remove(channel)
        await clock.advance(0.1)
        assert tele.value == 30  # upstream never noticed
        assert channel.stats.runs == 11
        assert [v async for v in values] == list(range(22, 41, 2))
