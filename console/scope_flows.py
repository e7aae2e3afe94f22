"""Scope channels that are outputs of the dataflow graph, and channels added at run time.

Besides the raw telemetry, the scope plots, per board, the observer's estimates
(``<board>.observer.q_l``, ...; the ``<board>.observer`` flow's ``Estimate`` of every frame)
and the power terms and balances (``<board>.power.p_s``, ...; ``power_terms`` of each of
those estimates under the belief it was made with, the same function as the
``<board>.power`` flow). A scope connection subscribes to the observer flow, so it sees
every estimate, stamped with the board time of the frame that produced it.

A derived channel (``calc.<name>``: the sum, difference or product of two channels, or one
channel scaled, times ``scale``) is a flow added to the running graph, ``calc.<name>``,
triggered by the frames of its first channel's board; its value is ``(board time [s],
value)``. It shows in the flows panel, any scope may plot it, and it can be removed again.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any, Final

from backend.dataflow import DataflowError, Flow, Kind, on
from backend.observer import Estimate, ObserverParams, PowerTerms, power_terms
from console.errors import ConsoleError
from console.flows import DERIVED, ConsoleFlows
from console.observer import ERROR_LABELS, ESTIMATE_LABELS, POWER_GROUPS

#: Prefix of the run-time channels (their board field too) and of their flows.
CALC: Final = "calc"
#: How two channels combine.
OPS: Final = ("sum", "difference", "product", "scale")
MAX_CALC: Final = 32
_NAME: Final = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


class ScopeChannelError(ConsoleError):
    """A refused scope request (``channels`` names unknown channels, when that is why)."""

    def __init__(self, code: str, message: str, channels: tuple[str, ...] = ()) -> None:
        super().__init__(code, message)
        self.channels = channels


@dataclass(frozen=True, slots=True)
class GraphLabel:
    """One channel read from a graph flow's value."""

    key: str
    """Channel key, e.g. ``observer.q_l``."""
    label: str
    unit: str
    kind: str
    """``observer`` or ``power``."""
    field: str
    """Attribute of the ``Estimate`` or ``PowerTerms``."""


def graph_labels() -> tuple[GraphLabel, ...]:
    """The estimate and power channels every board has."""
    out = [
        GraphLabel(f"observer.{e.key}", e.label, e.unit, "observer", e.key) for e in ESTIMATE_LABELS
    ]
    for _group, terms in POWER_GROUPS:
        out += [GraphLabel(f"power.{k}", label, "W", "power", k) for k, label in terms]
    out += [GraphLabel(f"power.{k}", label, "W", "power", k) for k, label in ERROR_LABELS]
    return tuple(out)


@dataclass(frozen=True, slots=True)
class CalcSpec:
    """What a run-time derived channel computes: ``scale * (a op b)`` (``scale * a``)."""

    name: str
    op: str
    a: str
    b: str | None
    scale: float
    unit: str

    def to_json(self) -> dict[str, Any]:
        """The definition as the API reports it."""
        return {"name": self.name, "op": self.op, "a": self.a, "b": self.b, "scale": self.scale}

    @property
    def label(self) -> str:
        """e.g. ``1 × (Bench.rotor_angle_rad − Bench.joint_angle_rad)``."""
        sign = {"sum": "+", "difference": "−", "product": "×"}.get(self.op)
        inner = self.a if sign is None else f"{self.a} {sign} {self.b}"
        return f"{self.scale:g} × ({inner})"


@dataclass(frozen=True, slots=True)
class Reader:
    """Where a channel's value is in the graph: a flow, and how to read a float from it."""

    flow: str
    """Name of the graph flow holding the value."""
    read: Callable[[Any], float]
    time_board: str
    """The board whose frames stamp (and trigger) a value made from it."""


class CalcFlow:
    """The function of a ``calc.<name>`` flow: frame time and the combined value."""

    def __init__(self, spec: CalcSpec, readers: tuple[Reader, ...]) -> None:
        self.spec = spec
        self._readers = readers
        self.time_board = readers[0].time_board
        """The board whose frames trigger and stamp it."""

    def __call__(self, frame: Any, *values: Any) -> tuple[float, float]:
        a = self._readers[0].read(values[0])
        b = self._readers[1].read(values[1]) if len(self._readers) > 1 else 0.0
        op = self.spec.op
        out = (
            a + b
            if op == "sum"
            else a - b
            if op == "difference"
            else a * b
            if op == "product"
            else a
        )
        return frame.board_time_us * 1e-6, self.spec.scale * out


def reader_of(flows: ConsoleFlows, channel: str, kinds: Mapping[str, str]) -> Reader:
    """How to read ``channel`` (``<board>.<key>``; ``kinds`` maps names to their kind)."""
    kind = kinds.get(channel)
    board, _, key = channel.partition(".")
    if kind is None:
        raise ScopeChannelError("UNKNOWN_CHANNEL", f"unknown channel {channel!r}", (channel,))
    if kind == "telemetry":
        return Reader(f"{board}.telemetry", lambda f, k=key: float(getattr(f.telemetry, k)), board)
    if kind == "derived":
        fn = next(d.fn for d in DERIVED if d.key == key)
        return Reader(f"{board}.telemetry", fn, board)
    if kind == "observer":
        name = key.partition(".")[2]
        return Reader(f"{board}.observer", lambda e, n=name: float(getattr(e, n)), board)
    if kind == "power":
        name = key.partition(".")[2]
        return Reader(f"{board}.power", lambda p, n=name: float(getattr(p, n)), board)
    calc = flows.graph[f"{CALC}.{key}"]
    return Reader(calc.name, lambda v: float(v[1]), _calc_fn(calc).time_board)


def calc_specs(flows: ConsoleFlows) -> list[CalcSpec]:
    """The run-time derived channels now in the graph."""
    return [fn.spec for f in flows.graph if f.name.startswith(f"{CALC}.") and (fn := _calc(f))]


def add_calc(
    flows: ConsoleFlows, body: object, kinds: Mapping[str, str], units: Mapping[str, str]
) -> CalcSpec:
    """Validate ``body`` (``{name, op, a, b, scale}``) and add its flow to the graph."""
    if not isinstance(body, dict):
        raise ScopeChannelError("BAD_MESSAGE", "a derived channel is a JSON object")
    extra = sorted(set(body) - {"name", "op", "a", "b", "scale"})
    if extra:
        raise ScopeChannelError("BAD_MESSAGE", f"unexpected key(s) {', '.join(extra)}")
    name, op, a, b = body.get("name"), body.get("op"), body.get("a"), body.get("b")
    scale = body.get("scale", 1.0)
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ScopeChannelError(
            "BAD_MESSAGE", "name must be a letter then up to 31 letters, digits or _"
        )
    if op not in OPS:
        raise ScopeChannelError("BAD_MESSAGE", f"op must be one of {', '.join(OPS)}, got {op!r}")
    if type(scale) not in (int, float) or not math.isfinite(scale) or abs(scale) > 1e12:
        raise ScopeChannelError("BAD_MESSAGE", f"scale must be a finite number, got {scale!r}")
    wanted = [a] if op == "scale" else [a, b]
    if op == "scale" and b is not None:
        raise ScopeChannelError("BAD_MESSAGE", "scale takes one channel (a); leave b out")
    if not all(isinstance(c, str) for c in wanted):
        raise ScopeChannelError("BAD_MESSAGE", f"{op} needs channel name(s) in a and b")
    unknown = tuple(c for c in wanted if c not in kinds)
    if unknown:
        raise ScopeChannelError(
            "UNKNOWN_CHANNEL", f"unknown channels: {', '.join(unknown)}", unknown
        )
    flow_name = f"{CALC}.{name}"
    if flow_name in flows.graph:
        raise ScopeChannelError("DUPLICATE", f"a channel {flow_name} exists: remove it first")
    if len(calc_specs(flows)) >= MAX_CALC:
        raise ScopeChannelError("TOO_MANY", f"at most {MAX_CALC} derived channels")
    readers = tuple(reader_of(flows, c, kinds) for c in wanted)
    unit_a = units.get(wanted[0], "")
    unit = unit_a if op in ("sum", "difference", "scale") else f"{unit_a}·{units.get(b or '', '')}"
    spec = CalcSpec(name, op, wanted[0], None if op == "scale" else wanted[1], float(scale), unit)
    clock = flows.sources[readers[0].time_board]
    fn = CalcFlow(spec, readers)
    inputs: list[Flow[Any]] = [clock, *(flows.graph[r.flow] for r in readers)]
    try:
        flows.graph.flow(fn, inputs=inputs, trigger=on(clock), kind=Kind.INLINE, name=flow_name)
    except DataflowError as err:
        raise ScopeChannelError("BAD_MESSAGE", str(err)) from err
    return spec


def remove_calc(flows: ConsoleFlows, name: str) -> None:
    """Remove ``calc.<name>`` from the graph; refused while another derived channel reads it."""
    flow_name = f"{CALC}.{name}"
    if flow_name not in flows.graph or _calc(flows.graph[flow_name]) is None:
        raise ScopeChannelError("UNKNOWN_CHANNEL", f"no derived channel {flow_name}", (flow_name,))
    readers = [f.name for f in flows.graph[flow_name].dependents]
    if readers:
        raise ScopeChannelError(
            "IN_USE", f"{flow_name} is read by {', '.join(readers)}: remove those first"
        )
    flows.graph.remove(flow_name)


def sample_power(est: Estimate, params: ObserverParams, field: str) -> float:
    """One power term of ``est`` (what the ``<board>.power`` flow computes for it)."""
    terms: PowerTerms = power_terms(est, params)
    return float(getattr(terms, field))


def power_fields() -> tuple[str, ...]:
    """Every field of ``PowerTerms``."""
    return tuple(f.name for f in fields(PowerTerms))


def _calc(flow: Flow[Any]) -> CalcFlow | None:
    fn = flow.fn
    return fn if isinstance(fn, CalcFlow) else None


def _calc_fn(flow: Flow[Any]) -> CalcFlow:
    fn = _calc(flow)
    if fn is None:
        raise ScopeChannelError("UNKNOWN_CHANNEL", f"{flow.name} is not a derived channel")
    return fn
