"""bench.busy_poll: the loop polls without blocking while on, and blocks again after."""

from __future__ import annotations

import asyncio
import time

from bench.busy_poll import BusyPoll
from bench.loop_watch import LoopWatch


async def _idle_turns(busy: bool) -> tuple[float, int, bool]:
    """The loop thread's CPU over a 50 ms sleep and the loop's turns in it; whether the
    loop's own selector is back afterwards."""
    loop = asyncio.get_running_loop()
    own = getattr(loop, "_selector", None)
    spinning = BusyPoll(loop)
    assert spinning.available
    if busy:
        spinning.start()
    watch = LoopWatch(loop)
    cpu = time.thread_time()
    with watch:
        await asyncio.sleep(0.05)
    cpu = time.thread_time() - cpu
    spinning.stop()
    return cpu, watch.turns.count, getattr(loop, "_selector", None) is own


def test_a_busy_polled_loop_spins_through_a_sleep_and_blocks_again_after() -> None:
    idle_cpu, idle_turns, _ = asyncio.run(_idle_turns(busy=False))
    busy_cpu, busy_turns, restored = asyncio.run(_idle_turns(busy=True))
    assert restored
    # Asleep, the loop polls about once and uses next to no CPU; spinning, it polls turn
    # after turn and keeps the CPU (a busy machine takes some of it, never most at once).
    assert idle_turns <= 3 and idle_cpu < 0.01
    assert busy_turns > 100 and busy_cpu > 0.02
