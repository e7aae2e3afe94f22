"""bench.loop_watch: the loop's turns are timed from poll to poll, whole stalls included."""

from __future__ import annotations

import asyncio
import random
import time

from bench.loop_watch import LoopWatch, TurnTimes


def test_a_stall_is_seen_whole_and_the_selector_is_given_back() -> None:
    async def run() -> tuple[TurnTimes, float, bool]:
        loop = asyncio.get_running_loop()
        own = getattr(loop, "_selector", None)
        watch = LoopWatch(loop)
        assert watch.available
        with watch:
            began = time.perf_counter()
            # A 60 ms stall that begins 10 ms into a 50 ms sleep: the sleeper wakes only
            # about 20 ms late, but the loop took in nothing for the whole 60 ms.
            loop.call_later(0.01, time.sleep, 0.06)
            await asyncio.sleep(0.05)
            await asyncio.sleep(0.01)  # a few more turns after the stall
        return watch.turns, began, getattr(loop, "_selector", None) is own

    turns, began, restored = asyncio.run(run())
    assert restored
    assert turns.count >= 3 and turns.over >= 1
    assert turns.max_s >= 0.06  # the stall itself, from the poll before it to the one after
    # The longest turn began at the poll before the stall: after the sleep was set up, and
    # no later than the stall's own start (10 ms in, plus however late the timer fired).
    assert began <= turns.max_began <= began + 0.01 + (turns.max_s - 0.06) + 0.01


def test_turn_quantiles_match_the_sorted_turns_within_a_bin_and_memory_is_bounded() -> None:
    rng = random.Random(7)
    turns = TurnTimes(over_s=0.002)
    values = [rng.lognormvariate(-9.0, 1.5) for _ in range(20_000)]
    for k, v in enumerate(values):
        turns.add(float(k), v)
    bins = len(turns.bins)
    for _ in range(20_000):
        turns.add(0.0, 1e-9)  # below the lowest bin: counted, no new storage
    assert len(turns.bins) == bins
    ordered = sorted(values + [1e-9] * 20_000)
    at = len(ordered) - 1
    for q in (0.5, 0.9, 0.99):
        exact = ordered[int(q * at)]
        assert exact <= turns.quantile(q) <= exact * 1.011 or exact < 1e-6
    assert turns.max_s == max(values) and turns.max_began == float(values.index(max(values)))
    assert turns.over == sum(1 for v in values if v > 0.002)
    assert turns.count == 40_000
