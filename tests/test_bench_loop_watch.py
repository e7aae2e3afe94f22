"""bench.loop_watch: the loop's turns are timed from poll to poll, whole stalls included."""

from __future__ import annotations

import asyncio
import gc
import itertools
import os
import random
import subprocess
import sys
import time

import pytest

from bench.affinity import this_thread_on
from bench.loop_watch import LoopWatch
from bench.turn_times import TurnTimes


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


def _spin(seconds_of_cpu: float) -> None:
    """Burn the calling thread's CPU for ``seconds_of_cpu`` (however long that takes)."""
    end = time.thread_time() + seconds_of_cpu
    while time.thread_time() < end:
        pass


def test_a_long_turn_is_split_into_cpu_and_the_rest_and_its_frames_counted() -> None:
    handled = [0]

    def work() -> None:
        handled[0] += 3
        _spin(0.02)

    def nap() -> None:
        handled[0] += 1
        time.sleep(0.03)

    async def run() -> TurnTimes:
        loop = asyncio.get_running_loop()
        # Over 15 ms: the two turns below, and no ordinary one unless the machine is swamped.
        with LoopWatch(loop, over_s=0.015, items=lambda: handled[0]) as watch:
            loop.call_soon(work)
            await asyncio.sleep(0.01)
            loop.call_soon(nap)
            await asyncio.sleep(0.01)
        return watch.turns

    turns = asyncio.run(run())
    long = turns.long_turns()
    assert long["turns"] == turns.over >= 2
    assert turns.long_items == 4  # 3 frames in one, 1 in the other (none in any other turn)
    # The spin's 20 ms are CPU; the nap's 30 ms are neither CPU nor a wait to run.
    assert 0.0195 <= turns.long_cpu_s <= 0.022
    assert turns.long_wall_s >= 0.05
    # Only the spin can be mostly CPU (or, on a busy machine, mostly waiting to run).
    assert turns.busy <= 1 and turns.busy + turns.preempted <= turns.over - 1


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs sched_setaffinity")
def test_a_turn_that_shares_its_core_with_two_spinners_is_seen_preempted() -> None:
    core = min(os.sched_getaffinity(0))
    spin = "print('spinning', flush=True)\nwhile True: pass"
    spinners = [
        subprocess.Popen([sys.executable, "-c", spin], stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    try:
        for child in spinners:
            os.sched_setaffinity(child.pid, {core})
            assert child.stdout is not None and child.stdout.readline() == "spinning\n"

        async def run() -> TurnTimes:
            loop = asyncio.get_running_loop()
            with LoopWatch(loop) as watch:
                loop.call_soon(_spin, 0.02)
                await asyncio.sleep(0.01)
            return watch.turns

        with this_thread_on((core,)):
            turns = asyncio.run(run())
    finally:
        for child in spinners:
            child.kill()
            child.wait()
    # Three on one core: the loop ran about a third of the spin's turn and waited the rest.
    assert turns.preempted >= 1 and turns.busy == 0
    assert turns.long_wait_s > 0.5 * turns.long_wall_s
    assert turns.long_cpu_s == pytest.approx(0.02, abs=0.0025)


def test_every_turn_s_cpu_is_kept_apart_from_its_wall_time() -> None:
    async def run() -> LoopWatch:
        loop = asyncio.get_running_loop()
        with LoopWatch(loop, over_s=0.015, cpu_over_s=0.01) as watch:
            loop.call_soon(_spin, 0.02)  # a turn of 20 ms of CPU
            await asyncio.sleep(0.01)
            loop.call_soon(time.sleep, 0.03)  # a turn of 30 ms of wall and no CPU to speak of
            await asyncio.sleep(0.01)
        return watch

    watch = asyncio.run(run())
    assert watch.cpu.count == watch.turns.count >= 3
    assert watch.cpu.over == 1  # the spin only: the nap's turn was long but idle
    assert 0.0195 <= watch.cpu.max_s <= 0.022
    assert watch.turns.max_s >= 0.03


def test_long_turns_keep_their_times_without_setting_off_the_collector() -> None:
    # Every turn counts as long here; 3,000 kept spans as tuples would pass gen0's threshold.
    assert gc.isenabled()  # else no collection could happen and the test could not fail

    async def run() -> tuple[LoopWatch, int, int]:
        loop = asyncio.get_running_loop()
        watch = LoopWatch(loop, over_s=0.0)
        gc.collect()
        before = gc.get_stats()[0]["collections"]
        with watch:
            for _ in range(3000):
                await asyncio.sleep(0)
        return watch, watch.turns.over, gc.get_stats()[0]["collections"] - before

    watch, long_turns, collections = asyncio.run(run())
    spans = watch.long_spans()
    assert long_turns >= 2900 and len(spans) == long_turns
    assert all(b1 + d1 <= b2 for (b1, d1, _), (b2, _, _) in itertools.pairwise(spans))
    assert all(d > 0.0 and cpu >= 0.0 for _, d, cpu in spans)
    assert collections == 0
