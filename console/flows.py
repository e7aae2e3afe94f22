"""The console's dataflow graph: each board's telemetry as a source, and flows derived from it.

Every telemetry frame (full board rate) is pushed into ``<board>.telemetry``; the derived
flows below run inline on each frame. The page reads their latest values with the decimated
telemetry and their statistics in the flows panel (``flows_json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from backend.dataflow import Flow, FlowFault, FlowStats, Graph, Source
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, PWM_FULL_SCALE


def _rotor_angle_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.position / COUNTS_PER_RAD


def _joint_angle_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.twin_pos / COUNTS_PER_RAD


def _deflection_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.deflection / COUNTS_PER_RAD


def _joint_torque_nm(frame: TelemetryFrame) -> float:
    return frame.telemetry.torque_mnm / 1000.0


def _electrical_power_w(frame: TelemetryFrame) -> float:
    # Power into the motor terminals, v_a * i, with v_a = duty * V_supply (seed's P_s).
    t = frame.telemetry
    return (t.pwm / PWM_FULL_SCALE) * t.v_supply_v * t.current_a


def _latency_us(frame: TelemetryFrame) -> float:
    # Meaningful against the emulator (same monotonic clock); a real board's clock is its own.
    return float(frame.host_time_us - frame.board_time_us)


@dataclass(frozen=True, slots=True)
class DerivedFlow:
    """A flow computed from one board's telemetry frame."""

    key: str
    """Name suffix, e.g. ``joint_angle_rad`` (flow ``Hip.joint_angle_rad``)."""
    label: str
    unit: str
    fn: Callable[[TelemetryFrame], float]


#: The derived channels of every board, shown beside the raw telemetry.
DERIVED: Final = (
    DerivedFlow("rotor_angle_rad", "q_r rotor", "rad", _rotor_angle_rad),
    DerivedFlow("joint_angle_rad", "q_l joint", "rad", _joint_angle_rad),
    DerivedFlow("deflection_rad", "q_e spring", "rad", _deflection_rad),
    DerivedFlow("joint_torque_nm", "τ motor at joint", "Nm", _joint_torque_nm),
    DerivedFlow("electrical_power_w", "P v_a·i", "W", _electrical_power_w),
    DerivedFlow("latency_us", "board→host latency", "µs", _latency_us),
)


class ConsoleFlows:
    """The graph and the handles of its flows, per board."""

    def __init__(self, graph: Graph, boards: list[str]) -> None:
        self.graph = graph
        self.sources: dict[str, Source[TelemetryFrame]] = {}
        self.derived: dict[str, dict[str, Flow[float]]] = {}
        for board in boards:
            source = graph.source(f"{board}.telemetry")
            self.sources[board] = source
            self.derived[board] = {
                d.key: graph.flow(d.fn, inputs=[source], name=f"{board}.{d.key}") for d in DERIVED
            }

    def push(self, board: str, frame: TelemetryFrame) -> None:
        """Feed one frame of ``board`` (event-loop thread)."""
        self.sources[board].push(frame)

    def telemetry_hz(self, board: str) -> float:
        """Frames per second arriving from ``board`` (the source flow's push rate)."""
        graph = self.graph
        rate = self.sources[board].stats.rate_hz(graph.clock.now(), graph.rate_window_s)
        return round(rate, 1)

    def derived_json(self, board: str) -> dict[str, float | None]:
        """Latest derived values of ``board`` (None before the first frame or while faulted)."""
        out: dict[str, float | None] = {}
        for key, flow in self.derived[board].items():
            value = flow.value_or(float("nan"))
            out[key] = None if value != value or flow.faulted else round(value, 6)
        return out

    def flows_json(self) -> list[dict[str, Any]]:
        """Every flow's rate, compute time, skips and errors, for the flows panel."""
        return [_flow_stats_json(s) for s in self.graph.stats().flows]


def derived_schema() -> list[dict[str, str]]:
    """Labels and units of the derived channels."""
    return [{"key": d.key, "label": d.label, "unit": d.unit} for d in DERIVED]


def _fault_text(fault: FlowFault | None) -> str | None:
    return None if fault is None else str(fault)


def _flow_stats_json(s: FlowStats) -> dict[str, Any]:
    return {
        "name": s.name,
        "kind": s.kind,
        "trigger": s.trigger,
        "rate_hz": round(s.rate_hz, 1),
        "p50_us": round(s.compute_p50_us, 2),
        "p99_us": round(s.compute_p99_us, 2),
        "runs": s.runs,
        "skips": s.skips,
        "errors": s.errors,
        "faulted": s.faulted,
        "last_error": _fault_text(s.last_error),
    }
