"""The console's dataflow graph: each board's telemetry as a source, and flows derived from it.

Every telemetry frame (full board rate) is pushed into ``<board>.telemetry``; the derived
flows below run inline on each frame, and so do the HypoSEA observer (``<board>.observer``,
fed by the telemetry and by the belief ``<board>.observer_params``); its power balance
(``<board>.power``) is lazy, computed when the page reads it (console/observer.py). The page
reads their latest values with the decimated telemetry and their statistics in the flows
panel (``flows_json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from backend.dataflow import Flow, FlowFault, FlowStats, Graph, Kind, Source, every, on
from backend.observer import Estimate, ObserverParams, PowerTerms, power_terms
from console.boards import BoardHub
from console.fields import electrical_power_w
from console.observer import DeflectionServo, ObserverStage, estimate_json, power_json
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, InputMode

#: Period of the torque Mode's deflection servo [s] (setpoints to the board at 100 Hz).
_SERVO_PERIOD_S: Final = 0.01


def _rotor_angle_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.position / COUNTS_PER_RAD


def _joint_angle_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.twin_pos / COUNTS_PER_RAD


def _deflection_rad(frame: TelemetryFrame) -> float:
    return frame.telemetry.deflection / COUNTS_PER_RAD


def _joint_torque_nm(frame: TelemetryFrame) -> float:
    return frame.telemetry.torque_mnm / 1000.0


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
    DerivedFlow("electrical_power_w", "P v_a·i", "W", electrical_power_w),
    DerivedFlow("latency_us", "board→host latency", "µs", _latency_us),
)


class ConsoleFlows:
    """The graph and the handles of its flows, per board."""

    def __init__(
        self,
        graph: Graph,
        boards: list[str],
        beliefs: dict[str, ObserverParams] | None = None,
        hub: BoardHub | None = None,
    ) -> None:
        self.graph = graph
        self.sources: dict[str, Source[TelemetryFrame]] = {}
        self.derived: dict[str, dict[str, Flow[float]]] = {}
        self.observer_params: dict[str, Source[ObserverParams]] = {}
        self.estimates: dict[str, Flow[Estimate]] = {}
        self.power: dict[str, Flow[PowerTerms]] = {}
        self.deflection_goal: dict[str, Source[float | None]] = {}
        for board in boards:
            source = graph.source(f"{board}.telemetry")
            self.sources[board] = source
            self.derived[board] = {
                d.key: graph.flow(d.fn, inputs=[source], name=f"{board}.{d.key}") for d in DERIVED
            }
            belief = (beliefs or {}).get(board, ObserverParams())
            params = graph.source(f"{board}.observer_params", initial=belief)
            # Triggered by frames only: a new belief applies from the next frame on, and a
            # frame is never fed to the filter twice.
            stage = ObserverStage(configured_period_s=_configured_period(hub, board))
            estimate = graph.flow(
                stage, inputs=[source, params], trigger=on(source), name=f"{board}.observer"
            )
            self.observer_params[board] = params
            self.estimates[board] = estimate
            if hub is not None:
                self._add_servo(hub, board, estimate, params)
            # Lazy: the balance is only read at the page rate, so it costs nothing per frame.
            self.power[board] = graph.flow(
                power_terms, inputs=[estimate, params], kind=Kind.LAZY, name=f"{board}.power"
            )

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

    def params(self, board: str) -> ObserverParams:
        """The observer's belief for ``board``."""
        value: ObserverParams = self.observer_params[board].value
        return value

    def set_params(self, board: str, params: ObserverParams) -> None:
        """Replace the belief of ``board``'s observer (its filter restarts on the next frame)."""
        self.observer_params[board].push(params)

    def _add_servo(
        self, hub: BoardHub, board: str, estimate: Flow[Estimate], params: Source[ObserverParams]
    ) -> None:
        goal = self.graph.source(f"{board}.deflection_goal", initial=None)
        self.deflection_goal[board] = goal
        client = hub.client(board)
        servo = DeflectionServo(
            lambda target: hub.command(board, InputMode.POSITION, target, 0.0, 0),
            lambda: client.holding,
        )
        self.graph.flow(
            servo, inputs=[estimate, params, goal], trigger=every(_SERVO_PERIOD_S),
            name=f"{board}.deflection_servo",
        )  # fmt: skip

    def set_goal(self, board: str, q_e: float | None) -> None:
        """Start (a deflection [rad]) or stop (None) the torque Mode's servo of ``board``."""
        goal = self.deflection_goal.get(board)
        if goal is not None and goal.value != q_e:
            goal.push(q_e)

    def observer_json(self, board: str) -> dict[str, Any]:
        """Latest estimate and power terms of ``board`` (None before the first or while faulted)."""
        est, power = self.estimates[board], self.power[board]
        ready = est.has_value and not est.faulted
        terms = power.current() if ready else None  # reading the lazy flow computes it
        return {
            "estimate": estimate_json(est.value) if ready else None,
            "power": power_json(terms) if isinstance(terms, PowerTerms) else None,
            "fault": _fault_text(est.fault or power.fault),
        }

    def flows_json(self) -> list[dict[str, Any]]:
        """Every flow's rate, compute time, skips and errors, for the flows panel."""
        return [_flow_stats_json(s) for s in self.graph.stats().flows]


#: The unit of ``BCast Per`` [s].
HALF_MS_S: Final = 0.5e-3


def _configured_period(hub: BoardHub | None, board: str) -> Callable[[], float | None] | None:
    """Reads the broadcast period [s] of the config ``board`` holds (None: not known yet)."""
    if hub is None:
        return None
    client = hub.client(board)

    def period_s() -> float | None:
        config = client.config
        return None if config is None else config.bcast_period * HALF_MS_S

    return period_s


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
