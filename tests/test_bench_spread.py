"""bench.spread: quantiles of durations in 1 us bins match the sorted durations, in bounded
memory, with the long ones and those below zero counted too; whole microseconds exactly."""

from __future__ import annotations

import random

import pytest

from bench.spread import BIN_S, Spread


def test_quantiles_match_the_sorted_durations_within_a_bin_and_memory_is_bounded() -> None:
    rng = random.Random(11)
    spread = Spread(over_s=0.002, top_s=0.02)
    # Mostly tens of microseconds, a tail of ms, a few far beyond the bins, a few below zero
    # (a ticker that woke a hair early).
    values = [rng.lognormvariate(-9.5, 0.8) for _ in range(30_000)]
    values += [rng.uniform(0.002, 0.019) for _ in range(300)]
    values += [rng.uniform(0.03, 3.0) for _ in range(40)]
    values += [-rng.uniform(0.0, 5e-6) for _ in range(20)]
    rng.shuffle(values)
    bins = len(spread._bins)
    for k, v in enumerate(values):
        spread.add(v, float(k))
    assert len(spread._bins) == bins  # nothing grows with the count
    ordered = sorted(values)
    at = len(ordered) - 1
    for q in (0.0005, 0.5, 0.9, 0.99, 0.999, 0.9995):
        exact = ordered[int(q * at)]
        got = spread.quantile(q)
        if exact < 0:
            assert got == 0.0
        elif exact < 0.02:
            assert abs(got - exact) <= BIN_S / 2 * 1.0001  # the nearest bin's value
        else:
            assert exact <= got <= exact * 1.011
    assert spread.count == len(values)
    assert spread.over == sum(1 for v in values if v > 0.002)
    assert spread.max_s == max(values) and spread.max_began == float(values.index(max(values)))
    assert spread.quantile(1.0) == max(values)
    spread.clear()
    assert spread.count == spread.over == 0 and spread.quantile(0.5) == 0.0


def test_whole_microseconds_read_back_exactly() -> None:
    # Latencies from integer-microsecond stamps, fed as the bench feeds them (k * 1e-6).
    rng = random.Random(5)
    whole_us = [rng.randrange(0, 20_000) for _ in range(5_000)] + list(range(0, 400))
    spread = Spread(over_s=0.002, top_s=0.02)
    for k in whole_us:
        spread.add(k * 1e-6)
    ordered = sorted(whole_us)
    at = len(ordered) - 1
    for q in (0.0, 0.001, 0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99, 0.999, 1.0):
        assert spread.quantile(q) * 1e6 == pytest.approx(ordered[int(q * at)], abs=1e-6)
    # Every integer alone too: each one is its own bin, none read 1 us high or low.
    for k in range(0, 20_000, 97):
        one = Spread()
        one.add(k * 1e-6)
        one.add(k * 1e-6)
        assert round(one.quantile(0.0) * 1e6, 6) == k
