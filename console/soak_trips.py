"""Why a held board tripped in a soak, from what each part saw, and how often the link alone
could trip it.

A trip while an operator held and fed the board has one of three causes, told apart with the
link's trace of every host-to-board datagram (the sender's own send stamp, the link's choice
to drop or delay it, when it really forwarded it) and the emulator loop's stalls:

- ``link``: with the host's send times and the link's own drops and delays, no feed could
  have reached the board within the watchdog timeout, and the host sent regularly: the
  protocol's margin (heartbeat period versus timeout) was not enough for this link;
- ``host``: the host itself sent no feed for (nearly) a timeout: the console was late (a
  starved process or a blocked event loop), and the board was right to trip;
- ``starved``: the link meant to deliver a feed in time but the link process or the emulator
  loop handled it late (a starved machine or interpreter): not the protocol's fault.

``link_trip_bound`` is the matching arithmetic: an upper bound on the expected number of
link-caused trips in a run, for heartbeats alone (commands only add feeds).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Final

from drivers.messages import MsgType
from sim.link import Carried, LinkSpec
from sim.server import Stall

_COMMAND: Final = int(MsgType.COMMAND)
_HEARTBEAT: Final = int(MsgType.HEARTBEAT)
#: Samples of the heartbeat phase in ``link_trip_bound``.
_PHASES: Final = 200


@dataclass(frozen=True, slots=True)
class TripForensics:
    """One trip of a held board, and its cause (see the module docstring)."""

    cause: str
    """``link``, ``host`` or ``starved``."""
    board_gap_ms: float
    """Board clock: the trip minus the last feed the board saw."""
    host_gap_ms: float
    """The longest gap between the host's feed sends around the trip (its own stamps)."""
    planned_gap_ms: float
    """The trip minus the last arrival the link planned (host send + the link's delay)."""
    sent: int
    """Feeds the host sent in the window (the timeout and the link's delay before the trip)."""
    dropped: int
    """Of those, dropped by the link (loss)."""
    forward_late_ms: float
    """The latest the link's thread forwarded one of them after its planned time."""
    emulator_stall_ms: float
    """The longest emulator loop stall overlapping the window (0: none)."""
    emulator_overrun: bool
    """An emulator overrun (over 50 ms behind) overlapped the window."""

    def as_json(self) -> dict[str, Any]:
        """The report's form (milliseconds rounded to 0.1)."""
        return {
            "cause": self.cause,
            "board_gap_ms": round(self.board_gap_ms, 1),
            "host_gap_ms": round(self.host_gap_ms, 1),
            "planned_gap_ms": round(self.planned_gap_ms, 1),
            "sent": self.sent,
            "dropped": self.dropped,
            "forward_late_ms": round(self.forward_late_ms, 1),
            "emulator_stall_ms": round(self.emulator_stall_ms, 1),
            "emulator_overrun": self.emulator_overrun,
        }


def _feeds(trace: tuple[Carried, ...]) -> list[Carried]:
    """The datagrams that can feed a watchdog: COMMANDs and holding HEARTBEATs."""
    return [c for c in trace if c.kind == _COMMAND or (c.kind == _HEARTBEAT and c.hold)]


def overlapping(stalls: tuple[Stall, ...], start_ns: int, end_ns: int) -> list[Stall]:
    """The stalls that overlap [start_ns, end_ns]."""
    return [s for s in stalls if s.deadline_ns <= end_ns and s.end_ns >= start_ns]


def classify_trip(
    trip_ns: int,
    last_feed_ns: int,
    timeout_ns: int,
    spec: LinkSpec,
    trace: tuple[Carried, ...],
    stalls: tuple[Stall, ...],
) -> TripForensics:
    """The cause of a trip at ``trip_ns`` (board clock = host monotonic clock on loopback)."""
    max_delay_ns = round((spec.delay_s + spec.jitter_s) * 1e9)
    start = trip_ns - timeout_ns - max_delay_ns
    feeds = _feeds(trace)
    # Sends (the host's stamps) from the last one before the window up to the trip.
    before = [c for c in feeds if c.host_us * 1000 < start]
    inside = [c for c in feeds if start <= c.host_us * 1000 <= trip_ns]
    sends = [c.host_us * 1000 for c in before[-1:] + inside]
    edges = [start, *sends, trip_ns] if not before else [*sends, trip_ns]
    host_gap = max((b - a for a, b in itertools.pairwise(edges)), default=0)
    # Where the link meant each to arrive, counted from the host's send (so a proxy thread
    # that read it late does not count as link delay).
    planned = [
        c.host_us * 1000 + (c.due_ns - c.read_ns)
        for c in feeds
        if c.due_ns is not None and c.host_us * 1000 + (c.due_ns - c.read_ns) <= trip_ns
    ]
    planned_gap = trip_ns - max(planned, default=start)
    late_forward = [c.sent_ns - c.due_ns for c in inside if c.due_ns is not None and c.sent_ns > 0]
    near = overlapping(stalls, trip_ns - timeout_ns, trip_ns)
    # A gap this long at the host is the host's, whatever the link did: with the link's
    # jitter it can reach a timeout at the board.
    host_late = host_gap >= timeout_ns - 2 * round(spec.jitter_s * 1e9)
    # No feed planned in time: the host's lateness or the link's; else this process's.
    cause = ("host" if host_late else "link") if planned_gap > timeout_ns else "starved"
    return TripForensics(
        cause=cause,
        board_gap_ms=(trip_ns - last_feed_ns) / 1e6,
        host_gap_ms=host_gap / 1e6,
        planned_gap_ms=planned_gap / 1e6,
        sent=len(inside),
        dropped=sum(1 for c in inside if c.due_ns is None),
        forward_late_ms=max(late_forward, default=0) / 1e6,
        emulator_stall_ms=max((s.late_ns for s in near), default=0) / 1e6,
        emulator_overrun=any(s.overrun for s in near),
    )


def _uniform_in(low: float, high: float, a: float, b: float) -> float:
    """P(a < U <= b) for U uniform on [low, high] (a point mass when low == high)."""
    if high <= low:
        return 1.0 if a < low <= b else 0.0
    return max(0.0, min(b, high) - max(a, low)) / (high - low)


def _one_way(spec: LinkSpec) -> tuple[float, float, float]:
    """The link's delay of one datagram, ``max(0, delay + U(-jitter, jitter))`` as
    ``sim.link`` draws it: (the share delayed by exactly 0, then the uniform rest's bounds).
    A jitter above the delay clips that share at 0."""
    low, high = spec.delay_s - spec.jitter_s, spec.delay_s + spec.jitter_s
    if low >= 0.0 or high <= 0.0:
        return (0.0, max(0.0, low), max(0.0, high))
    return (-low / (high - low), 0.0, high)


def _delay_in(spec: LinkSpec, a: float, b: float) -> float:
    """P(a < D <= b) for the link's delay D of one datagram (reordering aside)."""
    at_zero, low, high = _one_way(spec)
    return at_zero * (1.0 if a < 0.0 <= b else 0.0) + (1.0 - at_zero) * _uniform_in(low, high, a, b)


def _sum_of_uniforms_cdf(low: float, high: float, s: float) -> float:
    """P(U1 + U2 <= s) for U1, U2 independent and uniform on [low, high]."""
    width = high - low
    if width <= 0:
        return 1.0 if s >= 2 * low else 0.0
    if s <= 2 * low:
        return 0.0
    if s >= 2 * high:
        return 1.0
    if s <= low + high:
        return (s - 2 * low) ** 2 / (2 * width**2)
    return 1.0 - (2 * high - s) ** 2 / (2 * width**2)


def round_trip_within(spec: LinkSpec, window_s: float) -> float:
    """P(a request and its answer both cross the link, the answer within ``window_s`` of the
    request): each way lost with ``spec.loss``, corrupted (and so dropped by its CRC) with
    ``spec.corrupt``, delayed by max(0, delay + uniform(-jitter, jitter)), and
    ``spec.reorder`` of them held back by delay + 2 jitter + 1 ms more, as ``sim.link`` does.
    The board's and the host's own time are left out."""
    at_zero, low, high = _one_way(spec)
    rest = 1.0 - at_zero

    def two_ways(s: float) -> float:
        # Each way at 0 or in the uniform rest (a jitter above the delay clips some at 0).
        if s < 0.0:
            return 0.0
        one = _uniform_in(low, high, -math.inf, s)
        return at_zero**2 + 2 * at_zero * rest * one + rest**2 * _sum_of_uniforms_cdf(low, high, s)

    extra = spec.delay_s + 2 * spec.jitter_s + 1e-3
    r = spec.reorder
    within = sum(
        weight * two_ways(window_s - held * extra)
        for held, weight in ((0, (1 - r) ** 2), (1, 2 * r * (1 - r)), (2, r**2))
    )
    crosses = (1.0 - spec.loss) * (1.0 - spec.corrupt)
    return crosses**2 * within


def unanswered_expected(
    spec: LinkSpec, tries: int, request_timeout_s: float, requests: int
) -> float:
    """The expected number of ``requests`` none of whose ``tries`` the link answers in time.

    The driver (``drivers.client``) sends try k at k timeouts and waits until the last try's
    timeout for an answer to any of them, so try k is answered when its round trip ends
    within (tries - k) timeouts (``round_trip_within``), each try on its own datagrams.
    Duplicates (each copy may arrive) and the driver's backlog wait (more time while its
    socket holds unread datagrams) are left out: both only help. A host or board that stalls
    makes more.
    """
    unanswered = 1.0
    for k in range(tries):
        unanswered *= 1.0 - round_trip_within(spec, (tries - k) * request_timeout_s)
    return requests * unanswered


def link_trip_bound(spec: LinkSpec, period_s: float, timeout_s: float, duration_s: float) -> float:
    """An upper bound on the expected number of watchdog trips the link alone causes.

    Heartbeats every ``period_s``, each lost with ``spec.loss`` (or corrupted, with
    ``spec.corrupt``) and otherwise delayed by max(0, delay + uniform(-jitter, jitter)); a
    reordered one is counted as lost (conservative: it may arrive too late or behind a
    newer one). If the board trips at some time t in a period, no feed
    arrived in (t - timeout, t], so none in the shorter window of timeout - period ending
    at the period's start: the bound is the number of periods times the largest probability
    of that window staying empty, over the heartbeats' phase. Commands, which also feed the
    watchdog, are left out (conservative again).
    """
    window = timeout_s - period_s
    if window <= 0:
        return math.inf
    high = max(0.0, spec.delay_s + spec.jitter_s)
    arrive = (1.0 - spec.loss) * (1.0 - spec.corrupt) * (1.0 - spec.reorder)
    worst = 0.0
    for k in range(_PHASES):
        # s: how long before the window's end a heartbeat was sent.
        s = period_s * k / _PHASES
        empty = 1.0
        while s <= window + high:
            empty *= 1.0 - arrive * _delay_in(spec, s - window, s)
            s += period_s
        worst = max(worst, empty)
    return duration_s / period_s * worst
