"""Per-board link accounting: sequence tracking and the counters a client reports."""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass
from enum import Enum

from drivers.errors import ProtocolReason
from drivers.protocol import U32

#: A backward jump larger than this is a board reboot, not a late frame.
RESET_JUMP = 10_000
#: A datagram numbered behind the newest whose board clock is this much further behind is
#: from a rebooted board (its clock and counter restarted); no late frame is half a second late.
RESET_CLOCK_US = 500_000
#: After this long without a datagram, the next one starts the count afresh, whatever its
#: number: the board went away (power, cable, restart) and what comes now is a new stream.
RESET_SILENCE_US = 1_000_000
#: How many recent sequence numbers are remembered to tell duplicates from late frames.
WINDOW = 256


@dataclass(frozen=True, slots=True)
class LatencyStats:
    """Summary of a set of durations [us]."""

    last: float
    p50: float
    p99: float
    max: float
    count: int

    @staticmethod
    def of(samples: deque[float] | list[float]) -> LatencyStats:
        """Summarise samples (all zero when there are none)."""
        if not samples:
            return LatencyStats(0.0, 0.0, 0.0, 0.0, 0)
        ordered = sorted(samples)
        n = len(ordered)
        return LatencyStats(
            last=samples[-1],
            p50=ordered[n // 2],
            p99=ordered[min(n - 1, (n * 99) // 100)],
            max=ordered[-1],
            count=n,
        )


@dataclass(frozen=True, slots=True)
class ClientCounters:
    """A snapshot of one board link's counters."""

    frames: int
    """Telemetry frames accepted."""
    lost: int
    """Board datagrams missing by sequence number (late arrivals are subtracted again)."""
    duplicates: int
    """Board datagrams seen before, dropped."""
    reordered: int
    """Board datagrams that arrived after a newer one (late telemetry is not made latest)."""
    resets: int
    """Board restarts detected by a large backward jump of the sequence number."""
    malformed: int
    """Datagrams rejected by the decoder, all reasons."""
    malformed_by_reason: tuple[tuple[str, int], ...]
    """Rejections per ``ProtocolReason`` value."""
    requests: int
    """Requests sent (config, MOVE, STOP, ...), retries not counted."""
    retries: int
    """Request re-sends after a timeout."""
    timeouts: int
    """Requests that got no answer after every retry."""
    refused: int
    """Requests the board answered with an error code."""
    unexpected: int
    """Valid replies nobody was waiting for (late answers to retried requests)."""
    commands_sent: int
    """COMMAND datagrams sent."""
    last_command_seq: int
    """Sequence number of the newest COMMAND sent (0 when none)."""
    last_command_applied: int
    """Newest COMMAND the board reports applied (telemetry last_cmd_seq)."""
    stream_drops: int
    """Frames a slow ``frames()`` consumer skipped (latest wins)."""
    callback_errors: int
    """Exceptions raised by ``subscribe`` callbacks (each skipped)."""
    rtt_us: LatencyStats
    """Round-trip time of requests, from the last send to the answer."""

    @property
    def total_rejected(self) -> int:
        """Everything received and not used as the latest telemetry."""
        return self.malformed + self.duplicates + self.reordered


class Arrival(Enum):
    """How a board datagram's sequence number relates to those seen before."""

    NEW = "new"
    """Newer than every datagram so far (gaps before it are counted lost)."""
    LATE = "late"
    """Older than the newest but not seen before: reordered on the way."""
    DUPLICATE = "duplicate"
    """Seen before."""


class SequenceTracker:
    """Classifies a board's sequence numbers (one counter per host, over every datagram)."""

    __slots__ = (
        "_last",
        "_last_arrival_us",
        "_last_time_us",
        "_recent",
        "duplicates",
        "lost",
        "reordered",
        "resets",
    )

    def __init__(self) -> None:
        self._last: int | None = None
        self._last_time_us: int | None = None
        self._last_arrival_us: int | None = None
        self._recent: set[int] = set()
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0
        self.resets = 0

    def accept(
        self, seq: int, board_time_us: int | None = None, arrival_us: int | None = None
    ) -> Arrival:
        """Record ``seq`` and classify it.

        ``board_time_us`` is the datagram's board clock and ``arrival_us`` the host's time of
        arrival, where known. A board that reboots numbers from 1 again: a datagram behind the
        newest by more than ``RESET_JUMP`` numbers, or whose clock is more than
        ``RESET_CLOCK_US`` behind the newest's, or the first after ``RESET_SILENCE_US`` of
        silence, starts the count afresh instead of being dropped as late until its numbers
        pass the old board's.
        """
        last = self._last
        previous_arrival = self._last_arrival_us
        if arrival_us is not None:
            self._last_arrival_us = arrival_us
            if previous_arrival is not None and arrival_us - previous_arrival > RESET_SILENCE_US:
                if last is not None and seq != last:
                    self.resets += 1
                last = None
        if last is None:
            self._start(seq, board_time_us)
            return Arrival.NEW
        diff = (seq - last) & U32
        if diff == 0 or seq in self._recent:
            self.duplicates += 1
            return Arrival.DUPLICATE
        if diff < 0x80000000:
            self.lost += diff - 1
            self._last = seq
            if board_time_us is not None:
                self._last_time_us = board_time_us
            self._remember(seq)
            return Arrival.NEW
        behind = (last - seq) & U32
        newest_time = self._last_time_us
        clock_restarted = (
            board_time_us is not None
            and newest_time is not None
            and board_time_us + RESET_CLOCK_US < newest_time
        )
        if behind > RESET_JUMP or clock_restarted:
            self.resets += 1
            self._start(seq, board_time_us)
            return Arrival.NEW
        if behind < WINDOW:
            # A late datagram fills a gap counted as lost when the newer one arrived.
            self.lost = max(0, self.lost - 1)
            self._remember(seq)
        self.reordered += 1
        return Arrival.LATE

    def _start(self, seq: int, board_time_us: int | None) -> None:
        self._last = seq
        self._last_time_us = board_time_us
        self._recent = {seq}

    def _remember(self, seq: int) -> None:
        self._recent.add(seq)
        if len(self._recent) > 2 * WINDOW:
            last = self._last if self._last is not None else seq
            self._recent = {s for s in self._recent if (last - s) & U32 < WINDOW}


class RejectCounter:
    """Counts decoder rejections by reason."""

    __slots__ = ("_by_reason",)

    def __init__(self) -> None:
        self._by_reason: Counter[str] = Counter()

    def add(self, reason: ProtocolReason) -> None:
        """Count one rejection."""
        self._by_reason[reason.value] += 1

    @property
    def total(self) -> int:
        """All rejections."""
        return sum(self._by_reason.values())

    def items(self) -> tuple[tuple[str, int], ...]:
        """Per-reason counts, sorted by reason."""
        return tuple(sorted(self._by_reason.items()))
