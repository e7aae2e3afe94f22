"""Dataflow engine: values, triggers, inline and lazy execution, faults, structure, stats.

Everything here is synchronous and deterministic: the graph is not started, time comes from a
ManualClock, and every assertion is about counts and values, never about wall-clock speed.
"""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import numpy as np
import pytest

from backend.dataflow import (
    NOTHING,
    CycleError,
    DataflowError,
    DuplicateNameError,
    Flow,
    FlowNotFoundError,
    FlowRemovedError,
    FlowStats,
    Freezer,
    Graph,
    HasDependentsError,
    Kind,
    ManualClock,
    MutableValueError,
    NoValueError,
    Trigger,
    TriggerError,
    every,
    fields_getter,
    freeze,
    freeze_array,
    on,
    on_any,
    predicate,
)
from backend.dataflow.latency import chain_latency, fanout_push_cost
from drivers.errors import JimiError


@dataclasses.dataclass(frozen=True, slots=True)
class Sample:
    """A frozen telemetry-like value with an array field."""

    t_s: float
    pos_rad: np.ndarray[Any, Any]


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def graph(clock: ManualClock) -> Graph:
    return Graph(clock=clock)


def collect(graph: Graph, flow: Flow[Any]) -> list[Any]:
    seen: list[Any] = []
    graph.subscribe(flow, seen.append)
    return seen


# -- immutable values ------------------------------------------------------------------------


def test_freeze_array_freezes_an_owning_array_in_place() -> None:
    a = np.zeros(3)
    frozen = freeze_array(a)
    assert frozen is a  # no copy for an array that owns its data
    with pytest.raises(ValueError):
        a[0] = 1.0


def test_freeze_array_copies_a_view_of_writeable_memory() -> None:
    base = np.zeros(4)
    frozen = freeze_array(base[1:])
    base[1] = 5.0  # the producer keeps writing its buffer...
    assert frozen[0] == 0.0  # ...and the frozen value does not change
    assert not frozen.flags.writeable


def test_fields_getter_returns_a_tuple_for_none_one_and_many_names() -> None:
    sample = Sample(0.5, np.zeros(2))
    assert fields_getter(())(sample) == ()
    assert fields_getter(["t_s"])(sample) == (0.5,)
    t_s, pos = fields_getter(("t_s", "pos_rad"))(sample)
    assert t_s == 0.5 and pos is sample.pos_rad


def test_freeze_walks_tuples_and_frozen_dataclasses() -> None:
    base = np.ones(4)
    value = freeze((1, Sample(0.5, base[:2]), np.arange(2)))
    assert not value[1].pos_rad.flags.writeable
    assert not value[2].flags.writeable
    base[0] = 9.0
    assert value[1].pos_rad[0] == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        value[1].t_s = 2.0  # type: ignore[misc]


def test_a_known_dataclass_type_is_checked_every_time() -> None:
    # The freezer remembers a type's fields and skips numbers-only instances in one pass;
    # a later instance of the same type holding an array or a list must still be caught.
    freezer = Freezer()
    plain = Sample(0.5, 2.0)  # type: ignore[arg-type]
    assert freezer(plain) is plain
    held = Sample(1.0, np.zeros(2))
    assert freezer(held) is held
    assert not held.pos_rad.flags.writeable
    with pytest.raises(MutableValueError, match="use a tuple"):
        freezer(Sample(2.0, [1.0]))  # type: ignore[arg-type]


def test_mutable_values_are_refused_with_a_hint() -> None:
    with pytest.raises(MutableValueError, match="use a tuple"):
        freeze([1, 2])

    @dataclasses.dataclass
    class Loose:
        x: int

    with pytest.raises(MutableValueError, match="frozen=True"):
        freeze(Loose(1))


def test_pushed_and_computed_values_are_immutable(graph: Graph) -> None:
    src = graph.source("pos")
    doubled = graph.flow(lambda a: a * 2, inputs=[src])
    as_sample = graph.flow(lambda a: Sample(1.0, a + 1), inputs=[src])
    buf = np.arange(3.0)
    src.push(buf)
    with pytest.raises(ValueError):
        buf[0] = 7.0  # the producer cannot modify a value it handed to the graph
    assert not doubled.value.flags.writeable
    assert not as_sample.value.pos_rad.flags.writeable
    with pytest.raises(MutableValueError):
        src.push({"a": 1})


def test_a_mutable_result_faults_the_flow(graph: Graph) -> None:
    src = graph.source("a")
    bad = graph.flow(lambda a: [a], inputs=[src], name="bad")
    src.push(1)
    assert bad.fault is not None
    assert bad.fault.type_name == "MutableValueError"


def test_a_flow_holds_one_value_and_counts_versions(graph: Graph) -> None:
    src = graph.source("a")
    plus = graph.flow(lambda a: a + 1, inputs=[src])
    versions = []
    for i in range(5):
        src.push(i)
        versions.append(plus.version)
    assert plus.value == 5
    assert versions == [1, 2, 3, 4, 5]
    assert src.version == 5


def test_value_before_the_first_raises_a_clear_error(graph: Graph) -> None:
    src = graph.source("a")
    with pytest.raises(NoValueError, match="'a' has no value yet"):
        _ = src.value
    assert src.value_or(3) == 3
    assert not src.has_value
    assert graph.source("b", initial=2.5).value == 2.5


# -- triggers ----------------------------------------------------------------------------------


def test_a_flow_reads_b_but_recomputes_only_when_a_changes(graph: Graph) -> None:
    a = graph.source("a")
    b = graph.source("b", initial=10)
    total = graph.flow(lambda x, y: x + y, inputs=[a, b], trigger=on(a))
    seen = collect(graph, total)
    a.push(1)
    b.push(20)  # read, not a trigger
    b.push(30)
    a.push(2)
    assert seen == [11, 32]


def test_on_any_recomputes_on_every_input(graph: Graph) -> None:
    a = graph.source("a", initial=1)
    b = graph.source("b", initial=10)
    total = graph.flow(lambda x, y: x + y, inputs=[a, b], trigger=on_any)
    seen = collect(graph, total)
    b.push(20)
    a.push(2)
    assert seen == [21, 22]


def test_predicate_trigger_filters_on_input_values(graph: Graph) -> None:
    level = graph.source("level")
    alarm = graph.flow(lambda v: f"high {v}", inputs=[level], trigger=predicate(lambda v: v > 5))
    seen = collect(graph, alarm)
    for v in (1, 7, 3, 9):
        level.push(v)
    assert seen == ["high 7", "high 9"]


def test_triggers_combine_with_or_and_and(graph: Graph) -> None:
    a = graph.source("a", initial=0)
    b = graph.source("b", initial=0)
    c = graph.source("c", initial=0)
    either = graph.flow(lambda *v: v, inputs=[a, b, c], trigger=on(a) | on(b), name="either")
    gated = graph.flow(
        lambda x, y, z: x,
        inputs=[a, b, c],
        trigger=on(a) & predicate(lambda x, y, z: z > 0),
        name="gated",
    )
    runs_either = either.stats.runs
    runs_gated = gated.stats.runs
    c.push(1)  # neither a nor b
    assert either.stats.runs == runs_either
    b.push(1)
    assert either.stats.runs == runs_either + 1
    assert gated.stats.runs == runs_gated  # b is not a
    a.push(5)
    assert gated.value == 5
    c.push(-1)
    a.push(6)
    assert gated.value == 5  # the predicate refused
    assert str(either.trigger) == "on(a) | on(b)"


def test_trigger_mistakes_are_refused_clearly(graph: Graph) -> None:
    a = graph.source("a")
    b = graph.source("b")
    with pytest.raises(TriggerError, match="not an input"):
        graph.flow(lambda x: x, inputs=[a], trigger=on(b))
    with pytest.raises(TriggerError, match="period > 0"):
        every(0)
    with pytest.raises(TriggerError, match="cannot be combined with &"):
        _ = on(a) & every(0.1)
    with pytest.raises(TriggerError):
        on()
    assert isinstance(every(0.1) | on(a), Trigger)


def test_returning_nothing_keeps_the_value_and_stops_the_wave(graph: Graph) -> None:
    src = graph.source("a")
    evens = graph.flow(lambda v: v if v % 2 == 0 else NOTHING, inputs=[src], name="evens")
    after = graph.flow(lambda v: v * 10, inputs=[evens], name="after")
    for v in (2, 3, 5, 4):
        src.push(v)
    assert evens.value == 4
    assert evens.version == 2
    assert after.stats.runs == 2


def test_a_diamond_recomputes_once_per_push_on_consistent_inputs(graph: Graph) -> None:
    src = graph.source("a")
    left = graph.flow(lambda v: v + 1, inputs=[src], name="left")
    right = graph.flow(lambda v: v * 2, inputs=[src], name="right")
    calls: list[tuple[int, int]] = []

    def join(x: int, y: int) -> int:
        calls.append((x, y))
        return x + y

    graph.flow(join, inputs=[left, right])
    for v in range(4):
        src.push(v)
    assert calls == [(v + 1, v * 2) for v in range(4)]


def test_a_push_from_inside_a_wave_waits_for_the_wave_to_finish(graph: Graph) -> None:
    a = graph.source("a")
    b = graph.source("b", initial=0)
    calls: list[tuple[int, int]] = []

    def pair(x: int, y: int) -> tuple[int, int]:
        calls.append((x, y))
        return (x, y)

    graph.subscribe(a, lambda v: b.push(v * 10))  # reacts to a by pushing b
    graph.flow(pair, inputs=[a, b], name="pair")
    a.push(1)
    # First the wave of a (b still old), then the wave of b: never a wave inside a wave.
    assert calls == [(1, 0), (1, 10)]


# -- execution kinds: inline and lazy -------------------------------------------------------------


async def test_a_chain_of_ten_inline_flows_updates_within_the_push_call(graph: Graph) -> None:
    src = graph.source("src")
    last: Flow[Any] = src
    for i in range(10):
        last = graph.flow(lambda v: v + 1, inputs=[last], name=f"f{i}")
    loop_ran: list[bool] = []
    asyncio.get_running_loop().call_soon(loop_ran.append, True)
    src.push(0)
    # No await since the push: the loop has not run an iteration, yet the chain is done.
    assert last.value == 10
    assert loop_ran == []
    await asyncio.sleep(0)
    assert loop_ran == [True]


def test_a_lazy_flow_computes_only_when_read_on_the_latest_inputs(graph: Graph) -> None:
    src = graph.source("a")
    calls: list[int] = []

    def expensive(v: int) -> int:
        calls.append(v)
        return v * v

    square = graph.flow(expensive, inputs=[src], kind=Kind.LAZY, name="square")
    for v in range(5):
        src.push(v)
    assert calls == []  # nobody read it
    assert square.value == 16
    assert square.value == 16  # cached
    assert calls == [4]
    src.push(7)
    src.push(8)
    assert calls == [4]
    assert square.value == 64
    assert calls == [4, 8]
    assert square.stats.skips == 5  # the values for 0..3 and for 7 were never computed


def test_lazy_flows_chain_and_feed_readers(graph: Graph) -> None:
    src = graph.source("a")
    calls: list[str] = []

    def tracked(tag: str) -> Any:
        def fn(v: int) -> int:
            calls.append(tag)
            return v + 1

        return fn

    first = graph.flow(tracked("first"), inputs=[src], kind=Kind.LAZY, name="first")
    second = graph.flow(tracked("second"), inputs=[first], kind=Kind.LAZY, name="second")
    src.push(1)
    src.push(2)
    assert calls == []
    assert second.value == 4
    assert calls == ["first", "second"]
    eager = graph.flow(lambda v: v * 100, inputs=[second], name="eager")
    assert eager.value == 400  # computed at once from the cached lazy value
    src.push(3)  # the eager reader pulls the lazy chain within the wave
    assert eager.value == 500


# -- fault containment -----------------------------------------------------------------------------


def test_an_exception_faults_only_its_flow_and_recovers(graph: Graph, clock: ManualClock) -> None:
    src = graph.source("a")
    inverse = graph.flow(lambda v: 1 / v, inputs=[src], name="inverse")
    below = graph.flow(lambda v: v * 2, inputs=[inverse], name="below")
    sibling = graph.flow(lambda v: v + 1, inputs=[src], name="sibling")
    src.push(2)
    clock.spend(1.5)
    src.push(0)
    assert inverse.faulted
    assert inverse.fault is not None
    assert inverse.fault.type_name == "ZeroDivisionError"
    assert "division by zero" in inverse.fault.message
    assert inverse.fault.at_s == 1.5
    assert "ZeroDivisionError" in inverse.fault.traceback
    assert inverse.value == 0.5  # the last good value stays readable
    assert below.value == 1.0 and below.stats.runs == 1  # not fed the failure
    assert sibling.value == 1  # the sibling kept running
    src.push(4)
    assert not inverse.faulted
    assert inverse.value == 0.25
    assert below.value == 0.5
    snap = graph.stats()["inverse"]
    assert snap.errors == 1 and snap.fault is None
    assert snap.last_error is not None and snap.last_error.type_name == "ZeroDivisionError"


def test_a_failing_subscriber_is_counted_and_does_not_stop_others(graph: Graph) -> None:
    src = graph.source("a")

    def broken(_: object) -> None:
        raise RuntimeError("display gone")

    bad = graph.subscribe(src, broken)
    seen = collect(graph, src)
    plus = graph.flow(lambda v: v + 1, inputs=[src])
    src.push(1)
    src.push(2)
    assert seen == [1, 2]
    assert plus.value == 3
    assert bad.errors == 2
    assert bad.last_error is not None and bad.last_error.message == "display gone"
    assert graph.stats()["a"].subscriber_errors == 2


def test_a_failing_lazy_flow_does_not_raise_its_error_to_the_reader(graph: Graph) -> None:
    src = graph.source("a")
    lazy = graph.flow(lambda v: 1 // v, inputs=[src], kind=Kind.LAZY, name="lazy")
    src.push(0)
    with pytest.raises(NoValueError):
        _ = lazy.value  # no good value yet; the ZeroDivisionError stays in the flow
    assert lazy.fault is not None and lazy.fault.type_name == "ZeroDivisionError"
    src.push(1)
    assert lazy.value == 1
    assert lazy.fault is None


def test_a_failing_predicate_faults_the_flow(graph: Graph) -> None:
    src = graph.source("a")
    flow = graph.flow(lambda v: v, inputs=[src], trigger=predicate(lambda v: 1 / v > 0))
    src.push(0)
    assert flow.fault is not None and flow.fault.type_name == "ZeroDivisionError"
    src.push(1)
    assert flow.value == 1 and flow.fault is None


# -- structure: add, remove, rewire, introspection ----------------------------------------------


def test_a_flow_added_later_computes_at_once_and_follows_updates(graph: Graph) -> None:
    pos = graph.source("pos", initial=3.0)
    scope = graph.flow(lambda v: v * 10, inputs=[pos], name="scope")
    assert scope.value == 30.0
    pos.push(4.0)
    assert scope.value == 40.0


def test_removal_is_refused_while_others_read_the_flow(graph: Graph) -> None:
    src = graph.source("a")
    mid = graph.flow(lambda v: v, inputs=[src], name="mid")
    graph.flow(lambda v: v, inputs=[mid], name="leaf")
    with pytest.raises(HasDependentsError, match=r"'leaf'.*cascade=True") as info:
        graph.remove(mid)
    assert info.value.dependents == ("leaf",)
    assert "mid" in graph and "leaf" in graph


def test_cascade_removal_detaches_downstream_cleanly(graph: Graph) -> None:
    src = graph.source("a")
    mid = graph.flow(lambda v: v + 1, inputs=[src], name="mid")
    leaf = graph.flow(lambda v: v + 1, inputs=[mid], name="leaf")
    keep = graph.flow(lambda v: v, inputs=[src], name="keep")
    sub = graph.subscribe(leaf, lambda _: None)
    src.push(1)
    removed = graph.remove("mid", cascade=True)
    assert removed == ("leaf", "mid")  # readers first
    assert sub.closed
    assert src.dependents == [keep]
    src.push(2)
    assert keep.value == 2
    assert leaf.stats.runs == 1
    with pytest.raises(FlowRemovedError):
        _ = leaf.value
    with pytest.raises(FlowRemovedError):
        graph.flow(lambda v: v, inputs=[mid])
    graph.remove(src, cascade=True)
    with pytest.raises(FlowRemovedError, match="removed source 'a'"):
        src.push(3)
    assert len(graph) == 0


def test_nodes_edges_and_topological_order(graph: Graph) -> None:
    a = graph.source("a")
    b = graph.source("b")
    s = graph.flow(lambda x, y: x + y, inputs=[a, b], trigger=on(a), name="sum")
    graph.flow(lambda v: v, inputs=[s], kind=Kind.LAZY, name="view")
    names = [n.name for n in graph.nodes()]
    assert names == ["a", "b", "sum", "view"]
    assert {(e.source, e.target, e.triggers) for e in graph.edges()} == {
        ("a", "sum", True),
        ("b", "sum", False),
        ("sum", "view", True),
    }
    node = graph.nodes()[2]
    assert (node.kind, node.trigger, node.inputs) == ("inline", "on(a)", ("a", "b"))
    order = graph.topological_order()
    for flow in order:
        assert all(order.index(i) < order.index(flow) for i in flow.inputs)
    dot = graph.to_dot()
    assert '"b" -> "sum" [style=dashed]' in dot and dot.startswith("digraph")


def test_rewiring_into_a_cycle_is_refused_and_changes_nothing(graph: Graph) -> None:
    src = graph.source("src")
    a = graph.flow(lambda v: v + 1, inputs=[src], name="a")
    b = graph.flow(lambda v: v + 1, inputs=[a], name="b")
    c = graph.flow(lambda v: v + 1, inputs=[b], name="c")
    with pytest.raises(CycleError, match="a -> b -> c -> a") as info:
        graph.rewire(a, [c])
    assert info.value.cycle == ("a", "b", "c", "a")
    with pytest.raises(CycleError, match="a -> a"):
        graph.rewire(a, [a])
    assert a.inputs == (src,)
    assert a.dependents == [b]
    src.push(0)
    assert c.value == 3


def test_rewire_moves_a_flow_to_new_inputs(graph: Graph) -> None:
    hip = graph.source("hip", initial=1.0)
    knee = graph.source("knee", initial=2.0)
    channel = graph.flow(lambda v: v * 10, inputs=[hip], name="channel")
    after = graph.flow(lambda v: v + 1, inputs=[channel], name="after")
    graph.rewire(channel, ["knee"])
    assert channel.value == 20.0 and after.value == 21.0
    hip.push(5.0)
    assert channel.value == 20.0
    knee.push(3.0)
    assert after.value == 31.0
    assert hip.dependents == [] and knee.dependents == [channel]


def test_names_are_unique_and_lookups_say_what_exists(graph: Graph) -> None:
    graph.source("a")
    with pytest.raises(DuplicateNameError):
        graph.source("a")
    first = graph.flow(lambda: 1)
    second = graph.flow(lambda: 2)
    assert (first.name, second.name) == ("lambda", "lambda#2")
    assert first.value == 1  # a flow without inputs computes once, a constant
    with pytest.raises(FlowNotFoundError, match=r"no flow named 'zz'.*flows: a, lambda"):
        graph["zz"]
    with pytest.raises(DataflowError, match="sequence of flows"):
        graph.flow(lambda v: v, inputs="a")
    other = Graph()
    with pytest.raises(DataflowError, match="another graph"):
        other.flow(lambda v: v, inputs=[graph["a"]])


def test_one_exception_family_rooted_in_jimi_error() -> None:
    for error in (CycleError, FlowRemovedError, HasDependentsError, TriggerError, NoValueError):
        assert issubclass(error, DataflowError)
    assert issubclass(DataflowError, JimiError)
    assert issubclass(FlowNotFoundError, KeyError)


# -- statistics -----------------------------------------------------------------------------------


def test_stats_report_rate_compute_time_runs_and_skips(graph: Graph, clock: ManualClock) -> None:
    src = graph.source("a")
    graph.flow(lambda v: sum(range(200)) + v, inputs=[src], name="work")
    lazy = graph.flow(lambda v: v, inputs=[src], kind=Kind.LAZY, name="lazy")
    for i in range(100):
        src.push(i)
        clock.spend(0.01)  # 100 Hz
    _ = lazy.value
    snap = graph.stats()
    assert [f.name for f in snap.flows] == ["a", "work", "lazy"]
    w = snap["work"]
    assert isinstance(w, FlowStats)
    assert w.rate_hz == pytest.approx(100.0, rel=1e-6)
    assert w.runs == 100 and w.version == 100 and w.errors == 0
    assert 0.0 < w.compute_p50_us <= w.compute_p99_us
    assert snap["a"].rate_hz == pytest.approx(100.0, rel=1e-6)
    assert snap["lazy"].skips == 99 and snap["lazy"].runs == 1
    assert snap.faulted == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.runs = 0  # type: ignore[misc]
    clock.spend(5.0)  # idle for longer than the window
    assert graph.stats()["work"].rate_hz == 0.0


def test_latency_script_measures_the_chain() -> None:
    result = chain_latency(5, samples=500)
    assert 0.0 < result.p50_us <= result.p99_us
    assert fanout_push_cost(3, samples=200).p50_us > 0.0
    assert "5 inline flows" in str(result)
