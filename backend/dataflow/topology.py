"""Graph shape: topological order, reachability, cycle paths, and a drawable description."""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from .errors import CycleError
from .flow import Flow, Kind


@dataclass(frozen=True, slots=True)
class NodeInfo:
    """One flow, for drawing the graph."""

    name: str
    """The flow's name."""
    kind: str
    """``source``, ``inline``, ``pooled`` or ``lazy``."""
    trigger: str
    """The trigger as text."""
    period_s: float | None
    """The scheduled period, if any."""
    inputs: tuple[str, ...]
    """Names of the flows it reads, in argument order."""
    faulted: bool
    """True while the flow is faulted."""


@dataclass(frozen=True, slots=True)
class EdgeInfo:
    """A "reads" edge from an input to the flow that reads it."""

    source: str
    """The input flow's name."""
    target: str
    """The reading flow's name."""
    triggers: bool
    """True when a change of ``source`` can make ``target`` recompute (else it is only read)."""


def topological_order(flows: Iterable[Flow[Any]]) -> tuple[Flow[Any], ...]:
    """Every flow after all of its inputs (Kahn's algorithm); ties keep creation order.

    Raises ``CycleError`` if the flows are not acyclic, which wiring checks make impossible;
    this is the independent check the tests run after random rewiring.
    """
    nodes = {id(f): f for f in flows}
    missing = {key: len({id(i) for i in f.inputs if id(i) in nodes}) for key, f in nodes.items()}
    ready = [(f.serial, key) for key, f in nodes.items() if missing[key] == 0]
    heapq.heapify(ready)
    order: list[Flow[Any]] = []
    while ready:
        _, key = heapq.heappop(ready)
        flow = nodes[key]
        order.append(flow)
        for dep in flow.dependents:
            dep_key = id(dep)
            if dep_key in missing:
                missing[dep_key] -= 1
                if missing[dep_key] == 0:
                    heapq.heappush(ready, (dep.serial, dep_key))
    if len(order) != len(nodes):
        stuck = {key for key, count in missing.items() if count > 0}
        raise CycleError(_cycle_within(nodes[min(stuck)], stuck))
    return tuple(order)


def _cycle_within(start: Flow[Any], stuck: set[int]) -> tuple[str, ...]:
    """Walk stuck inputs from a flow Kahn's algorithm could not order until one repeats."""
    path: list[Flow[Any]] = [start]
    seen = {id(start): 0}
    node = start
    while True:
        # A stuck flow always has a stuck input, or it would have been ordered.
        node = next(i for i in node.inputs if id(i) in stuck)
        if id(node) in seen:
            loop = path[seen[id(node)] :]
            return tuple(f.name for f in reversed([*loop, node]))
        seen[id(node)] = len(path)
        path.append(node)


def descendants(flow: Flow[Any]) -> list[Flow[Any]]:
    """Every flow that reads ``flow`` directly or indirectly (not ``flow`` itself)."""
    seen: dict[int, Flow[Any]] = {}
    stack = list(flow.dependents)
    while stack:
        node = stack.pop()
        if id(node) not in seen:
            seen[id(node)] = node
            stack.extend(node.dependents)
    return list(seen.values())


def path_between(start: Flow[Any], goal: Flow[Any]) -> list[Flow[Any]] | None:
    """A chain ``start -> ... -> goal`` following dependents, or None if there is none."""
    parents: dict[int, Flow[Any] | None] = {id(start): None}
    nodes = {id(start): start}
    frontier = [start]
    while frontier:
        nxt: list[Flow[Any]] = []
        for node in frontier:
            if node is goal:
                chain = [node]
                parent = parents[id(node)]
                while parent is not None:
                    chain.append(parent)
                    parent = parents[id(parent)]
                return chain[::-1]
            for dep in node.dependents:
                if id(dep) not in parents:
                    parents[id(dep)] = node
                    nodes[id(dep)] = dep
                    nxt.append(dep)
        frontier = nxt
    return None


def propagation_plan(origin: Flow[Any]) -> tuple[Flow[Any], ...]:
    """The flows a change of ``origin`` may reach within one synchronous wave, in order.

    The walk stops below pooled flows: their results arrive later and start a wave of their
    own, so flows reachable only through them need not be looked at now.
    """
    seen: dict[int, Flow[Any]] = {}
    stack = list(origin.dependents)
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen[id(node)] = node
        if node.kind is not Kind.POOLED:
            stack.extend(node.dependents)
    return tuple(sorted(seen.values(), key=lambda f: (f.rank, f.serial)))


def rerank(flows: Iterable[Flow[Any]]) -> None:
    """Recompute ranks (longest path from a root) of ``flows``, given in topological order."""
    for flow in flows:
        flow.rank = 1 + max((i.rank for i in flow.inputs), default=-1)


def describe(flows: Iterable[Flow[Any]]) -> tuple[tuple[NodeInfo, ...], tuple[EdgeInfo, ...]]:
    """Nodes and edges of ``flows`` for drawing."""
    nodes: list[NodeInfo] = []
    edges: list[EdgeInfo] = []
    for flow in flows:
        nodes.append(
            NodeInfo(
                name=flow.name,
                kind=flow.kind.value,
                trigger="push" if flow.kind is Kind.SOURCE else flow.trigger.describe(),
                period_s=flow.trigger.period_s,
                inputs=tuple(i.name for i in flow.inputs),
                faulted=flow.fault is not None,
            )
        )
        seen: set[int] = set()
        for inp in flow.inputs:
            if id(inp) not in seen:
                seen.add(id(inp))
                triggers = any(w is inp for w in flow.watched)
                edges.append(EdgeInfo(inp.name, flow.name, triggers))
    return tuple(nodes), tuple(edges)


def to_dot(nodes: Iterable[NodeInfo], edges: Iterable[EdgeInfo]) -> str:
    """Graphviz text: boxes for sources, ellipses for flows, dashed edges that only read."""
    shapes = {"source": "box", "inline": "ellipse", "pooled": "doubleoctagon", "lazy": "note"}
    lines = ["digraph dataflow {", "  rankdir=LR;"]
    for node in nodes:
        label = f"{node.name}\\n{node.kind}: {node.trigger}"
        color = ', color="red"' if node.faulted else ""
        lines.append(f'  "{node.name}" [shape={shapes[node.kind]}, label="{label}"{color}];')
    for edge in edges:
        style = "" if edge.triggers else " [style=dashed]"
        lines.append(f'  "{edge.source}" -> "{edge.target}"{style};')
    lines.append("}")
    return "\n".join(lines)
