"""bench.loop_watch: the loop's turns are timed from poll to poll, whole stalls included."""

from __future__ import annotations

import asyncio
import time

from bench.loop_watch import LoopWatch


def test_a_stall_is_seen_whole_and_the_selector_is_given_back() -> None:
    async def run() -> tuple[list[float], bool]:
        loop = asyncio.get_running_loop()
        own = getattr(loop, "_selector", None)
        watch = LoopWatch(loop)
        assert watch.available
        with watch:
            # A 60 ms stall that begins 10 ms into a 50 ms sleep: the sleeper wakes only
            # about 20 ms late, but the loop took in nothing for the whole 60 ms.
            loop.call_later(0.01, time.sleep, 0.06)
            await asyncio.sleep(0.05)
            await asyncio.sleep(0.01)  # a few more turns after the stall
        return list(watch.turns), getattr(loop, "_selector", None) is own

    turns, restored = asyncio.run(run())
    assert restored
    assert len(turns) >= 3
    assert max(turns) >= 0.06  # the stall itself, from the poll before it to the one after
