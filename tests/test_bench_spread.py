"""bench.spread: quantiles of durations in 1 us bins match the sorted durations, in bounded
memory, with the long ones and those below zero counted too."""

from __future__ import annotations

import random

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
            assert exact <= got <= exact + BIN_S
        else:
            assert exact <= got <= exact * 1.011
    assert spread.count == len(values)
    assert spread.over == sum(1 for v in values if v > 0.002)
    assert spread.max_s == max(values) and spread.max_began == float(values.index(max(values)))
    assert spread.quantile(1.0) == max(values)
    spread.clear()
    assert spread.count == spread.over == 0 and spread.quantile(0.5) == 0.0
