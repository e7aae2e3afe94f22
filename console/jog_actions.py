"""What jog requests do: the operator's jog lease, stepped at the command rate in the graph.

The jog is one periodic flow of the console's graph, ``jog.setpoints`` (every
``JOG_PERIOD_S``), added by the first jog request. Its function, a ``JogDriver``, owns the
``JogLimiter`` (console/jog.py). Each run first ends the lease when its session is no longer
the operator (takeover, release, the page closed) or a board it moves is no longer held,
then asks the limiter for this period's setpoints, within the board's min/max position and
the observer's q_l limits at the present deflection, and sends them as POSITION commands.
So whatever goes wrong upstream, the jog stops within one command period, holding the last
setpoint. The flow's value (``JogState``) and statistics show in the flows panel.

The audit log gets one entry when a lease starts and one when it ends (``_LeaseRecord``),
not one per renewal.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Final, cast

from backend.dataflow import every
from console.errors import ConsoleError
from console.flows import ConsoleFlows
from console.jog import JOG_PERIOD_S, JogError, JogInput, JogLimiter, JogLimits, jog_limits
from console.messages import Jog
from console.runtime import ConsoleRuntime, Session
from drivers.messages import InputMode

#: Name of the jog's periodic flow in the console's graph.
JOG_FLOW: Final = "jog.setpoints"


@dataclass(frozen=True, slots=True)
class JogState:
    """The jog flow's value after each command period."""

    lease: int | None
    """The active lease (None: not jogging)."""
    session: str | None
    """Whose lease it is."""
    setpoints: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    """Setpoints sent in this period [counts]."""
    ended: str | None = None
    """Why the previous lease ended."""


@dataclass(slots=True)
class _LeaseRecord:
    """What the audit log says about one lease: who, from where, how far, how often renewed."""

    session: str
    client: str
    lease: int
    started_s: float
    renewals: int = 0
    start_counts: dict[str, int] = field(default_factory=dict)
    last_counts: dict[str, int] = field(default_factory=dict)


class JogDriver:
    """The function of the jog flow, and the request side of the same lease."""

    def __init__(self, runtime: ConsoleRuntime, flows: ConsoleFlows) -> None:
        self._runtime = runtime
        self._flows = flows
        self._clock = flows.graph.clock
        self.limiter = JogLimiter()
        self._start_q_e: dict[str, float] = {}
        """The deflection of each board when the lease ``_deflection_key`` started [rad]."""
        self._deflection_key: tuple[str | None, int | None] = (None, None)
        self._record: _LeaseRecord | None = None
        """The lease the audit log has seen start and not yet end."""

    # -- requests ------------------------------------------------------------------------------

    def request(self, session: Session, msg: Jog) -> dict[str, Any]:
        """Renew, start or release the jog lease of ``session`` (the operator only)."""
        runtime, limiter = self._runtime, self.limiter
        runtime.control.require(session.id, "Jog")
        for board in msg.axes:
            client = runtime.hub.client(board)  # an unknown board is named as such
            if msg.deadman and not client.holding:
                raise ConsoleError(
                    "NOT_ARMED", f"{board} is not held by this console: press MOVE first"
                )
            if msg.deadman:
                self.limits(board)  # no range to jog in: refused before anything moves
        limiter.accept(JogInput(session.id, msg.lease, msg.deadman, msg.axes, self._clock.now()))
        active = self._lease_key() == (session.id, msg.lease)
        self._audit_ended()
        if active:
            self._started(msg.axes)
            self._audit_started(session, msg.lease)
        return {
            "lease": msg.lease,
            "active": active,
            "ended": None if active else limiter.last_ended,
            "setpoints": {b: limiter.setpoint(b) for b in limiter.boards} if active else {},
            "limits": {b: limits_json(self.limits(b)) for b in msg.axes} if active else {},
        }

    def _lease_key(self) -> tuple[str | None, int | None]:
        return self.limiter.active_session, self.limiter.active_lease

    def _started(self, boards: Iterable[str]) -> None:
        """Note each board's deflection when the lease first moves it; end its torque Mode."""
        if self._deflection_key != self._lease_key():
            self._deflection_key = self._lease_key()
            self._start_q_e = {}
        for board in boards:
            if board not in self._start_q_e:
                estimate = self._flows.estimates[board]
                ready = estimate.has_value and not estimate.faulted
                self._start_q_e[board] = estimate.value.q_e if ready else 0.0
                self._flows.set_goal(board, None)  # the jog takes over from the torque Mode

    def end(self, reason: str, boards: Iterable[str] | None = None) -> bool:
        """End the lease (if it moves one of ``boards``, when given): the boards hold."""
        ended = self.limiter.end(reason, None if boards is None else tuple(boards))
        self._audit_ended()
        return ended

    # -- the audit log: one entry per lease start and end ----------------------------------------

    def _audit_started(self, session: Session, lease: int) -> None:
        record = self._record
        if record is not None and (record.session, record.lease) == (session.id, lease):
            record.renewals += 1
            return
        self._record = _LeaseRecord(session.id, session.client, lease, self._clock.now())
        limits = {b: limits_json(self.limits(b)) for b in self.limiter.boards}
        args = {"lease": lease, "boards": list(self.limiter.boards), "limits": limits}
        self._runtime.audit.event(session.id, session.client, "JogStart", args)

    def _audit_ended(self) -> None:
        """Log the end of the recorded lease once the limiter no longer jogs it."""
        record = self._record
        if record is None or self._lease_key() == (record.session, record.lease):
            return
        self._record = None
        moved = {b: record.last_counts[b] - record.start_counts[b] for b in record.last_counts}
        args = {
            "lease": record.lease,
            "reason": self.limiter.last_ended,
            "renewals": record.renewals,
            "moved_counts": moved,
            "seconds": round(self._clock.now() - record.started_s, 3),
        }
        self._runtime.audit.event(record.session, record.client, "JogEnd", args)

    def limits(self, board: str) -> JogLimits:
        """The jog range and rate of ``board`` now: its config, the observer's belief, the
        deflection when the lease started (now, before it starts) and the link's angle now."""
        flows = self._flows
        estimate = flows.estimates[board]
        ready = estimate.has_value and not estimate.faulted
        q_l = estimate.value.q_l if ready else None
        q_e = self._start_q_e.get(board) if self._deflection_key == self._lease_key() else None
        if q_e is None:
            q_e = estimate.value.q_e if ready else 0.0
        config = self._runtime.hub.client(board).config
        return jog_limits(config, flows.params(board), q_e, q_l)

    # -- the periodic flow -----------------------------------------------------------------------

    def __call__(self) -> JogState:
        runtime, limiter = self._runtime, self.limiter
        sid = limiter.active_session
        if sid is not None:
            if not runtime.control.is_operator(sid) or sid not in runtime.sessions:
                limiter.end(f"{sid} is no longer the operator")
            else:
                for board in limiter.boards:
                    if not runtime.hub.client(board).holding:
                        limiter.end(f"{board} is no longer held")
                        break
        here: dict[str, int | None] = {}
        limits: dict[str, JogLimits] = {}
        for board in limiter.boards:
            latest = runtime.hub.client(board).latest
            here[board] = None if latest is None else latest.telemetry.position
            try:
                limits[board] = self.limits(board)
            except JogError as err:
                limiter.end(f"{board}: {err}")
        step = limiter.step(self._clock.now(), here, limits)
        record = self._record
        for board, setpoint in step.setpoints.items():
            if record is not None and (record.session, record.lease) == (sid, step.lease):
                measured = here.get(board)
                record.start_counts.setdefault(board, setpoint if measured is None else measured)
                record.last_counts[board] = setpoint
            try:
                runtime.hub.command(board, InputMode.POSITION, setpoint, 0.0, 0)
            except ConsoleError as err:
                limiter.end(f"{board}: {err}")
        self._audit_ended()
        return JogState(step.lease, sid, step.setpoints, limiter.last_ended)


def jog_driver(runtime: ConsoleRuntime) -> JogDriver:
    """The console's jog driver, adding its flow to the graph on first use."""
    flows = runtime.flows
    if flows is None:
        raise ConsoleError("NOT_STARTED", "the console is still starting")
    graph = flows.graph
    if JOG_FLOW in graph:
        return cast(JogDriver, graph[JOG_FLOW].fn)
    driver = JogDriver(runtime, flows)
    graph.flow(driver, trigger=every(JOG_PERIOD_S), name=JOG_FLOW)
    return driver


def end_jog(runtime: ConsoleRuntime, boards: Iterable[str] | None, reason: str) -> None:
    """End a jog moving any of ``boards`` (all: None), e.g. on STOP, MOVE or a command."""
    flows = runtime.flows
    if flows is not None and JOG_FLOW in flows.graph:
        cast(JogDriver, flows.graph[JOG_FLOW].fn).end(reason, boards)


def limits_json(lim: JogLimits) -> dict[str, Any]:
    """A board's jog limits as the page reads them."""
    return {
        "low": lim.low_counts,
        "high": lim.high_counts,
        "rate_counts_s": lim.rate_counts_s,
        "may_raise": lim.may_raise,
        "may_lower": lim.may_lower,
    }
