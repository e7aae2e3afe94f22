"""Properties of the dataflow engine on random graphs: acyclic after any rewiring, and inline
propagation equal to a from-scratch evaluation, each flow running once per push."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.dataflow import CycleError, Flow, Graph, ManualClock, freeze


def offset_sum(offset: int) -> Callable[..., int]:
    def fn(*values: int) -> int:
        return sum(values) + offset

    return fn


def reference(flow: Flow[Any], offsets: dict[str, int], cache: dict[str, int]) -> int:
    """What ``flow`` should hold, computed from the sources without the engine."""
    if flow.name not in cache:
        if not flow.inputs:
            cache[flow.name] = flow.value
        else:
            parts = [reference(i, offsets, cache) for i in flow.inputs]
            cache[flow.name] = sum(parts) + offsets[flow.name]
    return cache[flow.name]


def wiring(graph: Graph) -> dict[str, tuple[str, ...]]:
    return {f.name: tuple(i.name for i in f.inputs) for f in graph}


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_random_graphs_stay_acyclic_and_propagate_like_a_reference(data: st.DataObject) -> None:
    graph = Graph(clock=ManualClock())
    sources = [graph.source(f"s{i}", initial=i) for i in range(3)]
    flows: list[Flow[Any]] = list(sources)
    offsets: dict[str, int] = {}
    for i in range(data.draw(st.integers(1, 10), label="flows")):
        inputs = data.draw(st.lists(st.sampled_from(flows), min_size=1, max_size=3))
        offsets[f"f{i}"] = i
        flows.append(graph.flow(offset_sum(i), inputs=inputs, name=f"f{i}"))
    derived = flows[len(sources) :]

    for _ in range(data.draw(st.integers(0, 6), label="rewires")):
        target = data.draw(st.sampled_from(derived))
        inputs = data.draw(st.lists(st.sampled_from(flows), min_size=1, max_size=3))
        before = wiring(graph)
        try:
            graph.rewire(target, inputs)
        except CycleError:
            assert wiring(graph) == before  # a refusal changes nothing
        else:
            assert target.inputs == tuple(inputs)
        order = graph.topological_order()
        position = {f.name: n for n, f in enumerate(order)}
        assert all(position[i.name] < position[f.name] for f in order for i in f.inputs)

    pushes = data.draw(st.lists(st.tuples(st.sampled_from(sources), st.integers(-50, 50))))
    for source, value in pushes:
        runs_before = {f.name: f.stats.runs for f in derived}
        source.push(value)
        reached = {f.name for f in graph if _reads(f, source)}
        for flow in derived:
            expected = 1 if flow.name in reached else 0
            assert flow.stats.runs - runs_before[flow.name] == expected
        cache: dict[str, int] = {}
        for flow in derived:
            assert flow.value == reference(flow, offsets, cache)


def _reads(flow: Flow[Any], source: Flow[Any]) -> bool:
    return any(i is source or _reads(i, source) for i in flow.inputs)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(allow_nan=False), min_size=1, max_size=8),
    st.integers(0, 3),
    st.integers(0, 3),
)
def test_frozen_arrays_never_change_whatever_the_producer_does(
    values: list[float], start: int, stop: int
) -> None:
    buffer = np.array(values)
    view = buffer[start : len(values) - stop] if start < len(values) - stop else buffer
    frozen = freeze(view)
    snapshot = frozen.copy()
    with contextlib.suppress(ValueError):  # the buffer itself may have been frozen in place
        buffer[:] = 123.0
    assert not frozen.flags.writeable
    assert np.array_equal(frozen, snapshot)
