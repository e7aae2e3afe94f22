"""Durations counted in fixed 1 us bins: quantiles of any number of them in bounded memory,
cheap enough to add one per frame inside the chain a benchmark measures.

``bench.turn_times.TurnTimes`` bins on a log scale (1 % wide) from 1 us to 100 s; its
``add`` takes a logarithm and costs about 3 us a call on a slow virtual machine, which at
three figures per frame is a tenth of the chain's own CPU. Here a duration below ``top_s``
is one multiplication and one list increment away from its bin; the few beyond (or below
zero) go to a ``TurnTimes``. A duration counts in the nearest bin, and a quantile is that
bin's value: within half a bin (0.5 us; 1 % beyond ``top_s``), and exact for whole
microseconds (latencies from integer-microsecond stamps: truncating ``k * 1e-6 * 1e6``
lands 28 % of integers ``k`` in bin ``k - 1``). The count, the count over a threshold and
the max (with when it began) are exact.
"""

from __future__ import annotations

from bench.turn_times import TurnTimes

#: Width of a bin [s].
BIN_S = 1e-6
_PER_BIN = 1e6  # 1 / BIN_S, exactly


class Spread:
    """Durations [s]: 1 us bins up to ``top_s``, a log histogram beyond, the max exact."""

    __slots__ = (
        "_beyond",
        "_bins",
        "_n",
        "_top_s",
        "count",
        "max_began",
        "max_s",
        "over",
        "over_s",
    )

    def __init__(self, over_s: float = 0.002, top_s: float = 0.02) -> None:
        self.over_s = over_s
        """The threshold ``over`` counts durations above."""
        self._n = round(top_s / BIN_S)
        self._top_s = self._n * BIN_S
        self._bins = [0] * (self._n + 1)  # bin n: just under top_s, rounded up
        self._beyond = TurnTimes(over_s=over_s)
        self.count = 0
        """How many durations were added."""
        self.over = 0
        """How many were longer than ``over_s``."""
        self.max_s = 0.0
        """The longest (0.0 before any, or when every one was negative)."""
        self.max_began = 0.0
        """``began`` of the longest."""

    def add(self, duration_s: float, began: float = 0.0) -> None:
        """Count one duration (``began``: when it began, kept for the longest)."""
        self.count += 1
        if 0.0 <= duration_s < self._top_s:
            self._bins[int(duration_s * _PER_BIN + 0.5)] += 1  # the nearest bin
        else:
            self._beyond.add(began, duration_s)  # rare: a long one, or below zero
        if duration_s > self.over_s:
            self.over += 1
        if duration_s > self.max_s:
            self.max_s = duration_s
            self.max_began = began

    def quantile(self, q: float) -> float:
        """The duration [s] at rank ``int(q * (count - 1))`` in order (its bin's value, never
        above the max; 0.0 for the negative ones)."""
        if not self.count:
            return 0.0
        rank = int(q * (self.count - 1))
        beyond = self._beyond.bins
        seen = beyond[0]  # below zero (nothing under 1 us reaches the log bins otherwise)
        if seen > rank:
            return 0.0
        for at, n in enumerate(self._bins):
            seen += n
            if seen > rank:
                return min(at * BIN_S, self.max_s)
        for at in range(1, len(beyond)):
            seen += beyond[at]
            if seen > rank:
                return min(self._beyond.bin_top_s(at), self.max_s)
        return self.max_s

    def clear(self) -> None:
        """Forget every duration."""
        self._bins = [0] * (self._n + 1)
        self._beyond.clear()
        self.count = self.over = 0
        self.max_s = self.max_began = 0.0
