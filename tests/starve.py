"""Starving this process's other threads (the emulator's loop) on purpose, for tests of
what a late loop does."""

from __future__ import annotations

import sys
import time


def hold_gil(ms: float) -> tuple[int, int]:
    """Keep the GIL for ``ms`` (no other thread of this process runs, the emulator's loop
    is starved): (start, end) [ns]. A switch interval longer than the hold means no other
    thread's request makes this one let go."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        start = time.monotonic_ns()
        end = start + round(ms * 1e6)
        while (now := time.monotonic_ns()) < end:
            pass
    finally:
        sys.setswitchinterval(interval)
    return start, now
