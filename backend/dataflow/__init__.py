"""The asynchronous dataflow engine of the JIMI console (seed 000, part V).

Immutable values flow through pure functions. A flow holds one value at a time and recomputes
when its trigger says so; dependencies (``inputs``) and the trigger are separate arguments::

    graph = Graph()
    pos = graph.source("hip.pos_counts")
    gain = graph.source("hip.gain", initial=1e-5)
    pos_rad = graph.flow(lambda c, k: c * k, inputs=[pos, gain], trigger=on(pos))
    graph.subscribe(pos_rad, print)
    pos.push(-859642)  # pos_rad recomputes now, synchronously; changing gain alone does not

Flows run inline (same task, lowest latency), pooled (worker threads, on the argument snapshot
taken when they triggered) or lazily (when read). Inputs arriving faster than a flow computes
are skipped, latest wins, and counted. An exception faults only its own flow.
"""

from .clock import Clock, ManualClock, MonotonicClock
from .errors import (
    CycleError,
    DataflowError,
    DuplicateNameError,
    FlowNotFoundError,
    FlowRemovedError,
    HasDependentsError,
    MutableValueError,
    NoValueError,
    TriggerError,
    WrongThreadError,
)
from .flow import Flow, Kind, Source
from .graph import Graph
from .stats import FlowFault, FlowStats, GraphStats
from .subscriptions import Subscription, Updates
from .topology import EdgeInfo, NodeInfo
from .triggers import Trigger, every, on, on_any, predicate
from .values import NO_VALUE, NOTHING, Freezer, Sentinel, fields_getter, freeze, freeze_array

__all__ = [
    "NOTHING",
    "NO_VALUE",
    "Clock",
    "CycleError",
    "DataflowError",
    "DuplicateNameError",
    "EdgeInfo",
    "Flow",
    "FlowFault",
    "FlowNotFoundError",
    "FlowRemovedError",
    "FlowStats",
    "Freezer",
    "Graph",
    "GraphStats",
    "HasDependentsError",
    "Kind",
    "ManualClock",
    "MonotonicClock",
    "MutableValueError",
    "NoValueError",
    "NodeInfo",
    "Sentinel",
    "Source",
    "Subscription",
    "Trigger",
    "TriggerError",
    "Updates",
    "WrongThreadError",
    "every",
    "fields_getter",
    "freeze",
    "freeze_array",
    "on",
    "on_any",
    "predicate",
]
