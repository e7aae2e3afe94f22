"""Clocks for the emulated boards: the host's monotonic clock, or one the caller advances."""

from __future__ import annotations

import time
from typing import Protocol

from sim.errors import SimError


class Clock(Protocol):
    """A source of monotonic time in nanoseconds."""

    def monotonic_ns(self) -> int:
        """Nanoseconds since an arbitrary, fixed origin; never decreases."""
        ...


class MonotonicClock:
    """The host's ``time.monotonic_ns``: a board on loopback shares the host's clock, so a
    reply's timestamp minus the request's send time is the one-way latency."""

    def monotonic_ns(self) -> int:
        """Nanoseconds of ``time.monotonic_ns``."""
        return time.monotonic_ns()


class ManualClock:
    """A clock that moves only when told to: for tests and faster-than-real-time runs."""

    __slots__ = ("now_ns",)

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        # Start away from zero so that "never" (0) and "now" differ from the first tick.
        self.now_ns = start_ns
        """The current time [ns]."""

    def monotonic_ns(self) -> int:
        """The current time [ns]."""
        return self.now_ns

    def advance(self, ns: int) -> None:
        """Move time forward by ``ns`` (negative steps are refused)."""
        if ns < 0:
            raise SimError(f"a monotonic clock cannot go back ({ns} ns); advance by >= 0")
        self.now_ns += ns
