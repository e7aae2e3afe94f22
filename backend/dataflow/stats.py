"""Per-flow statistics: counters kept cheaply on the hot path, snapshots as frozen values."""

from __future__ import annotations

import time
import traceback
from collections import deque
from dataclasses import dataclass
from typing import Final

# Bounds keep memory flat whatever the rate; percentiles come from the most recent samples.
_DURATION_SAMPLES: Final = 1024
_RATE_SAMPLES: Final = 8192


@dataclass(frozen=True, slots=True)
class FlowFault:
    """An exception caught inside a flow, kept for display."""

    type_name: str
    """The exception class name, e.g. ``ZeroDivisionError``."""
    message: str
    """``str(exception)``."""
    at_s: float
    """Graph-clock time of the failure (seconds)."""
    wall_time: float
    """Unix time of the failure, for humans."""
    traceback: str
    """The formatted traceback, for the console's detail view."""

    @classmethod
    def from_exception(
        cls, exc: BaseException, at_s: float, previous: FlowFault | None = None
    ) -> FlowFault:
        """Capture ``exc`` (raised at graph time ``at_s``).

        A flow failing on every tick fails the same way each time; reusing ``previous``'s
        traceback text then saves formatting one per failure (tens of microseconds).
        """
        type_name = type(exc).__name__
        message = str(exc)
        if previous is not None and (previous.type_name, previous.message) == (type_name, message):
            text = previous.traceback
        else:
            text = "".join(traceback.format_exception(exc))
        return cls(type_name, message, at_s, time.time(), text)

    def __str__(self) -> str:
        return f"{self.type_name}: {self.message}" if self.message else self.type_name


@dataclass(frozen=True, slots=True)
class FlowStats:
    """One flow's statistics at one moment, for the console."""

    name: str
    """The flow's name."""
    kind: str
    """``source``, ``inline``, ``pooled`` or ``lazy``."""
    trigger: str
    """The trigger as text, e.g. ``on(a) | every(0.01)``."""
    version: int
    """How many values the flow has produced."""
    runs: int
    """Computations attempted (successes and errors; pushes for a source)."""
    skips: int
    """Intermediate inputs dropped because a newer one arrived first (latest wins)."""
    errors: int
    """Computations that raised."""
    overruns: int
    """Scheduled ticks missed because the previous one ended after their deadline."""
    drops: int
    """Values dropped by bounded subscriber queues (``updates()``)."""
    subscriber_errors: int
    """Exceptions raised by subscriber callbacks (contained, counted here)."""
    rate_hz: float
    """Computation rate over the sliding window (0 when idle for a whole window)."""
    compute_p50_us: float
    """Median compute time of recent runs, microseconds."""
    compute_p99_us: float
    """99th percentile compute time of recent runs, microseconds."""
    fault: FlowFault | None
    """The current fault, or None when the last computation succeeded."""
    last_error: FlowFault | None
    """The most recent fault, kept after recovery."""

    @property
    def faulted(self) -> bool:
        """True while the flow is faulted."""
        return self.fault is not None


@dataclass(frozen=True, slots=True)
class GraphStats:
    """Every flow's statistics at one moment."""

    at_s: float
    """Graph-clock time of the snapshot."""
    flows: tuple[FlowStats, ...]
    """One entry per flow, in topological order."""

    def __getitem__(self, name: str) -> FlowStats:
        for flow in self.flows:
            if flow.name == name:
                return flow
        raise KeyError(name)

    @property
    def faulted(self) -> tuple[str, ...]:
        """Names of the faulted flows."""
        return tuple(flow.name for flow in self.flows if flow.fault is not None)


class StatsRecorder:
    """Mutable counters of one flow; touched only from the event-loop thread."""

    __slots__ = (
        "drops",
        "durations_ns",
        "errors",
        "last_error",
        "overruns",
        "runs",
        "skips",
        "stamps",
        "subscriber_errors",
    )

    def __init__(self) -> None:
        self.runs = 0
        self.skips = 0
        self.errors = 0
        self.overruns = 0
        self.drops = 0
        self.subscriber_errors = 0
        self.last_error: FlowFault | None = None
        self.stamps: deque[float] = deque(maxlen=_RATE_SAMPLES)
        """End times of recent runs (graph clock), for the rate."""
        self.durations_ns: deque[int] = deque(maxlen=_DURATION_SAMPLES)
        """Compute times of recent runs, for the percentiles."""

    def record_run(self, at_s: float, duration_ns: int) -> None:
        """Count one computation that ended at ``at_s`` and took ``duration_ns``."""
        self.runs += 1
        self.stamps.append(at_s)
        self.durations_ns.append(duration_ns)

    def record_push(self, at_s: float) -> None:
        """Count one value pushed into a source (no compute time)."""
        self.runs += 1
        self.stamps.append(at_s)

    def record_error(self, fault: FlowFault, duration_ns: int) -> None:
        """Count one computation that raised."""
        self.record_run(fault.at_s, duration_ns)
        self.errors += 1
        self.last_error = fault

    def rate_hz(self, now_s: float, window_s: float) -> float:
        """Events per second among those in the last ``window_s`` seconds."""
        stamps = self.stamps
        last = stamps[-1] if stamps else None
        if last is None or now_s - last > window_s:
            return 0.0
        first = last
        count = 0
        for stamp in reversed(stamps):
            if now_s - stamp > window_s:
                break
            first = stamp
            count += 1
        # (n - 1) intervals over their span: exact for a steady rate, whatever the phase.
        return (count - 1) / (last - first) if count >= 2 and last > first else 0.0

    def compute_percentiles_us(self) -> tuple[float, float]:
        """(p50, p99) of recent compute times in microseconds; zeros before any run."""
        if not self.durations_ns:
            return 0.0, 0.0
        ordered = sorted(self.durations_ns)
        top = len(ordered) - 1
        return ordered[round(0.50 * top)] / 1e3, ordered[round(0.99 * top)] / 1e3
