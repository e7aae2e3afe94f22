"""Durations (an event loop's turns) in a bounded histogram of 1 % wide log bins from 1 us
to 100 s, with the longest exactly and, for the turns over a threshold, what filled them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# Turns are binned on a log scale (1 % wide bins from 1 us to 100 s): a 600 s run has
# millions of turns, and a list of them all would grow without bound. Quantiles come back
# within a bin (1 %); the longest turn and the count over a threshold are exact.
_LOW_S = 1e-6
_RATIO = 1.01
_BINS = int(math.log(1e2 / _LOW_S) / math.log(_RATIO)) + 2
_PER_LOG = 1.0 / math.log(_RATIO)


@dataclass
class TurnTimes:
    """Turns of a loop [s] kept in a bounded histogram, with the longest turn exactly."""

    over_s: float = 0.002
    """The threshold ``over`` counts turns above."""
    count: int = 0
    """How many turns were recorded."""
    over: int = 0
    """How many turns lasted longer than ``over_s``."""
    max_s: float = 0.0
    """The longest turn."""
    max_began: float = 0.0
    """``time.perf_counter()`` when the longest turn began."""
    bins: list[int] = field(default_factory=lambda: [0] * _BINS)
    """Counts per log-spaced bin (bin 0 holds everything below 1 us)."""
    long_wall_s: float = 0.0
    """Sum of the turns over ``over_s``."""
    long_cpu_s: float = 0.0
    """The loop thread's CPU time within them."""
    long_wait_s: float = 0.0
    """Its wait in the run queue within them (0 where the OS does not say)."""
    long_items: int = 0
    """Items (frames) they handled."""
    preempted: int = 0
    """Turns over ``over_s`` spent more than half in the run queue."""
    busy: int = 0
    """Turns over ``over_s`` spent more than half on the CPU."""

    def add(self, began: float, turn_s: float) -> None:
        """Record one turn that began at ``began`` and lasted ``turn_s``."""
        self.count += 1
        if turn_s > self.over_s:
            self.over += 1
        if turn_s > self.max_s:
            self.max_s = turn_s
            self.max_began = began
        at = int(math.log(turn_s / _LOW_S) * _PER_LOG) + 1 if turn_s > _LOW_S else 0
        self.bins[min(at, _BINS - 1)] += 1

    def add_long(self, turn_s: float, cpu_s: float, wait_s: float, items: int) -> None:
        """What filled a turn over ``over_s`` (after ``add`` recorded its length)."""
        self.long_wall_s += turn_s
        self.long_cpu_s += cpu_s
        self.long_wait_s += wait_s
        self.long_items += items
        self.preempted += wait_s > 0.5 * turn_s
        self.busy += cpu_s > 0.5 * turn_s

    def long_turns(self) -> dict[str, float | int]:
        """The turns over ``over_s``: their count, mean wall, CPU and run-queue times [ms],
        mean items handled, and how many were mostly preempted or mostly busy."""
        n = self.over
        return {
            "turns": n,
            "wall_ms_mean": self.long_wall_s / n * 1e3 if n else 0.0,
            "cpu_ms_mean": self.long_cpu_s / n * 1e3 if n else 0.0,
            "run_queue_ms_mean": self.long_wait_s / n * 1e3 if n else 0.0,
            "frames_mean": self.long_items / n if n else 0.0,
            "preempted": self.preempted,
            "busy": self.busy,
        }

    def quantile(self, q: float) -> float:
        """The turn [s] at rank ``int(q * (count - 1))`` of the ordered turns (bin's upper edge)."""
        if not self.count:
            return 0.0
        rank = int(q * (self.count - 1))
        seen = 0
        for at, n in enumerate(self.bins):
            seen += n
            if seen > rank:
                return min(self.bin_top_s(at), self.max_s)
        return self.max_s

    @staticmethod
    def bin_top_s(at: int) -> float:
        """The upper edge [s] of bin ``at``."""
        return float(_LOW_S * _RATIO**at)

    def clear(self) -> None:
        """Forget every turn."""
        self.count = self.over = 0
        self.max_s = self.max_began = 0.0
        self.bins = [0] * _BINS
        self.long_wall_s = self.long_cpu_s = self.long_wait_s = 0.0
        self.long_items = self.preempted = self.busy = 0
