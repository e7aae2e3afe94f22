"""Jogging with a deadman: stick and key inputs turned into position setpoints, safely.

``JogLimiter`` is pure (no sockets, no clock of its own): the console feeds it the page's
jog messages (``accept``) and asks it once per command period for the setpoints to send
(``step``), with the time, each board's measured position and its ``JogLimits``.

The jog path is a lease. A lease starts when the page presses the deadman with a lease
number it has not used before, lives while messages keep renewing it, and ends for good on
release, on ``end`` (STOP, MOVE, another setpoint source, loss of control, the page closing)
or when no message arrives within ``lease_timeout_s``. Ending sends nothing: the board keeps
the last setpoint, so the leg holds where it is and never jumps back. An ended lease never
resumes: its number is refused from then on, and only a fresh press (a new number) jogs.

Each step moves a setpoint by at most ``rate_counts_s`` times the time since the previous
step (capped at ``max_step_s``, so a stalled loop never makes a leap), and keeps it inside
``[low_counts, high_counts]``; a board that starts outside may only move towards the range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Final

from backend.observer import ObserverParams
from console.errors import ConsoleError
from console.observer import rotor_target
from drivers.messages import COUNTS_PER_RAD, BoardConfig

#: The command period [s]: the console steps the jog, and the page renews its lease, at 50 Hz.
JOG_PERIOD_S: Final = 0.02
#: A lease not renewed for this long expires (a closed, frozen or disconnected page).
LEASE_TIMEOUT_S: Final = 0.25
#: The longest time one step integrates [s] (two periods: a late tick never leaps).
MAX_STEP_S: Final = 2 * JOG_PERIOD_S
#: Full-stick jog speed at the joint [rad/s]: slow enough to stop a 9 kg leg by hand.
JOG_JOINT_RATE_RAD_S: Final = 0.3
#: Boards one jog message may name.
MAX_JOG_AXES: Final = 8
#: Lease numbers the page may use (positive, fits a 32-bit integer).
MAX_LEASE: Final = 2**31 - 1


class JogError(ConsoleError):
    """A refused jog input (bad values, an ended lease, no range to jog in)."""


@dataclass(frozen=True, slots=True)
class JogLimits:
    """Where and how fast one board may be jogged."""

    low_counts: int
    """Lowest setpoint [counts]."""
    high_counts: int
    """Highest setpoint [counts]."""
    rate_counts_s: float
    """Largest setpoint speed [counts/s] (at full stick)."""
    may_raise: bool = True
    """False while the link sits at the end that raising the position moves it towards."""
    may_lower: bool = True
    """False while the link sits at the other end."""

    def __post_init__(self) -> None:
        if not self.low_counts < self.high_counts:
            raise JogError(
                "NO_JOG_RANGE",
                f"jog range [{self.low_counts}, {self.high_counts}] counts is empty: "
                "check min/max position and the observer's q_lmin/q_lmax",
            )
        if not (math.isfinite(self.rate_counts_s) and self.rate_counts_s > 0):
            raise JogError(
                "BAD_JOG_RATE", f"jog rate must be > 0 counts/s, got {self.rate_counts_s}"
            )


@dataclass(frozen=True, slots=True)
class JogInput:
    """One jog message as the limiter sees it."""

    session: str
    """The operator session that sent it."""
    lease: int
    """The page's lease number (a new one per press of the deadman)."""
    deadman: bool
    """True while the enable is held; False releases (ends the lease)."""
    axes: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    """Board name -> stick in [-1, 1] (fraction of the jog rate; + raises the position)."""
    at_s: float = 0.0
    """Arrival time on the console's clock [s]."""


@dataclass(frozen=True, slots=True)
class JogStep:
    """What one step of the limiter asks the console to do."""

    lease: int | None
    """The active lease (None: no jog)."""
    setpoints: Mapping[str, int]
    """POSITION setpoints to send now [counts] (empty: send nothing)."""
    ended: str | None = None
    """Why the lease ended in this step, if it did."""


_IDLE: Final = JogStep(None, MappingProxyType({}))


@dataclass(slots=True)
class _Lease:
    session: str
    lease: int
    axes: Mapping[str, float]
    renewed_s: float
    stepped_s: float
    setpoints: dict[str, float] = field(default_factory=dict)


class JogLimiter:
    """The server's jog path: leases in, rate- and range-limited setpoints out."""

    def __init__(
        self, lease_timeout_s: float = LEASE_TIMEOUT_S, max_step_s: float = MAX_STEP_S
    ) -> None:
        self.lease_timeout_s = lease_timeout_s
        self.max_step_s = max_step_s
        self._active: _Lease | None = None
        self._last_lease: dict[str, int] = {}
        self.last_ended: str | None = None
        """Why the previous lease ended (for the page)."""

    @property
    def active_lease(self) -> int | None:
        """The lease being jogged (None: none)."""
        return None if self._active is None else self._active.lease

    @property
    def active_session(self) -> str | None:
        """The session whose lease is active."""
        return None if self._active is None else self._active.session

    @property
    def boards(self) -> tuple[str, ...]:
        """Boards the active lease moves."""
        return () if self._active is None else tuple(self._active.axes)

    def setpoint(self, board: str) -> int | None:
        """The last setpoint sent to ``board`` by the active lease."""
        if self._active is None or board not in self._active.setpoints:
            return None
        return round(self._active.setpoints[board])

    def accept(self, inp: JogInput) -> None:
        """Take one jog message; ``JogError`` (changing nothing) when it may not jog."""
        axes = _checked_axes(inp.axes)
        if not 1 <= inp.lease <= MAX_LEASE:
            raise JogError("BAD_MESSAGE", f"lease must be in [1, {MAX_LEASE}], got {inp.lease}")
        active = self._active
        if active is not None and active.session == inp.session and active.lease == inp.lease:
            if not inp.deadman:
                self.end("released")
                return
            active.axes = _merge(active.axes, axes)
            active.renewed_s = inp.at_s
            return
        last = self._last_lease.get(inp.session, 0)
        if inp.lease <= last:
            if not inp.deadman:
                return  # releasing an ended lease again: already stopped
            raise JogError(
                "JOG_ENDED",
                f"jog lease {inp.lease} has ended ({self.last_ended or 'superseded'}); "
                "release the deadman and press it again to jog",
                field="lease",
            )
        self._remember(inp.session, inp.lease)
        if not inp.deadman:
            return  # a release of a lease that never jogged
        if active is not None:
            self.end(f"replaced by lease {inp.lease} of {inp.session}")
        self._active = _Lease(inp.session, inp.lease, axes, inp.at_s, inp.at_s)

    def end(self, reason: str, boards: tuple[str, ...] | None = None) -> bool:
        """End the active lease (only if it moves one of ``boards``, when given); True if so."""
        active = self._active
        if active is None or (boards is not None and not set(boards) & set(active.axes)):
            return False
        self._active = None
        self.last_ended = reason
        return True

    def step(
        self,
        now_s: float,
        here: Mapping[str, int | None],
        limits: Mapping[str, JogLimits],
    ) -> JogStep:
        """The setpoints of this command period (nothing once the lease has ended).

        ``here`` is each board's measured position [counts] (a lease starts from it);
        ``limits`` must name every board the lease moves, or the lease ends.
        """
        active = self._active
        if active is None:
            return _IDLE
        if not now_s - active.renewed_s <= self.lease_timeout_s:  # NaN times expire too
            self.end(f"expired: no jog message for {self.lease_timeout_s * 1000:.0f} ms")
            return JogStep(active.lease, MappingProxyType({}), self.last_ended)
        dt = min(max(now_s - active.stepped_s, 0.0), self.max_step_s)
        active.stepped_s = max(now_s, active.stepped_s)
        out: dict[str, int] = {}
        for board, stick in active.axes.items():
            lim = limits.get(board)
            start = active.setpoints.get(board)
            if start is None:
                measured = here.get(board)
                if measured is None:
                    self.end(f"{board} has no measured position to start from")
                    return JogStep(active.lease, MappingProxyType({}), self.last_ended)
                start = float(measured)
            if lim is None:
                self.end(f"no jog limits for {board}")
                return JogStep(active.lease, MappingProxyType({}), self.last_ended)
            new = _bounded(start, stick * lim.rate_counts_s * dt, lim)
            active.setpoints[board] = new
            out[board] = round(new)
        return JogStep(active.lease, MappingProxyType(out))

    def _remember(self, session: str, lease: int) -> None:
        last = self._last_lease
        last[session] = lease
        if len(last) > 64:  # sessions come and go: keep the recent ones only
            for old in list(last)[: len(last) - 64]:
                del last[old]


def _checked_axes(axes: Mapping[str, float]) -> Mapping[str, float]:
    """Axes clamped to [-1, 1]; non-finite values or too many boards are refused."""
    if len(axes) > MAX_JOG_AXES:
        raise JogError("BAD_MESSAGE", f"at most {MAX_JOG_AXES} boards per jog message")
    out: dict[str, float] = {}
    for board, value in axes.items():
        if not isinstance(board, str) or type(value) not in (int, float):
            raise JogError("BAD_MESSAGE", "axes must map board names to numbers", field="axes")
        if not math.isfinite(value):
            raise JogError("BAD_MESSAGE", f"axis {board!r} is {value}: not a number", field="axes")
        out[board] = min(max(float(value), -1.0), 1.0)
    return MappingProxyType(out)


def _merge(old: Mapping[str, float], new: Mapping[str, float]) -> Mapping[str, float]:
    """The lease's boards stay for its whole life (held at zero when left out)."""
    merged = {board: 0.0 for board in old}
    merged.update(new)
    return MappingProxyType(merged)


def _bounded(start: float, delta: float, lim: JogLimits) -> float:
    """``start + delta`` inside the range; from outside it, only towards the range."""
    if (delta > 0 and not lim.may_raise) or (delta < 0 and not lim.may_lower):
        return start
    low = min(lim.low_counts, start)
    high = max(lim.high_counts, start)
    new = min(max(start + delta, low), high)
    if start > lim.high_counts:
        new = min(new, start)  # above the range: may only come down
    elif start < lim.low_counts:
        new = max(new, start)
    return new


def jog_limits(
    config: BoardConfig | None,
    params: ObserverParams,
    q_e: float = 0.0,
    q_l: float | None = None,
    joint_rate_rad_s: float = JOG_JOINT_RATE_RAD_S,
) -> JogLimits:
    """The jog range of one board: its min/max position within the observer's q_l limits.

    The link limits ``q_lmin``, ``q_lmax`` map to rotor counts at the spring deflection
    ``q_e`` (``rotor_target``). Take ``q_e`` from when the jog started, not from each
    moment: a swinging link makes the deflection oscillate, and a range that moves with it
    would ratchet the setpoint outwards. ``q_l``, the link's estimated angle now, blocks
    motion further out once the link is at (or past) a limit. The rate is
    ``joint_rate_rad_s`` at the link.
    """
    if config is None:
        raise JogError("NO_CONFIG", "the board's config is unknown: Request Cfg first")
    if not math.isfinite(q_e):
        q_e = 0.0
    ends = (rotor_target(params, q_e, params.q_lmin), rotor_target(params, q_e, params.q_lmax))
    low = max(config.min_position, min(ends))
    high = min(config.max_position, max(ends))
    rate = abs(params.g1_reduction) * joint_rate_rad_s * COUNTS_PER_RAD
    # Which way the rotor moves the link: q_r = g1 (q_e - g2 q_l).
    raises_link = -params.g1_reduction * params.g2_reduction > 0
    at_max = q_l is not None and math.isfinite(q_l) and q_l >= params.q_lmax
    at_min = q_l is not None and math.isfinite(q_l) and q_l <= params.q_lmin
    up_blocked, down_blocked = (at_max, at_min) if raises_link else (at_min, at_max)
    return JogLimits(low, high, rate, may_raise=not up_blocked, may_lower=not down_blocked)
