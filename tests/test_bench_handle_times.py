"""bench.handle_times: the callbacks of a long loop turn are named with their own times."""

from __future__ import annotations

import asyncio
import time

from bench.handle_times import HandleTrace, handle_name
from bench.loop_watch import LoopWatch


def _burn(seconds: float) -> None:
    """Work on the CPU for ``seconds`` of this thread's CPU time."""
    until = time.thread_time() + seconds
    while time.thread_time() < until:
        pass


def test_a_long_turn_names_the_callback_that_took_its_cpu() -> None:
    async def run() -> tuple[HandleTrace, bool]:
        loop = asyncio.get_running_loop()
        trace = HandleTrace(loop)
        with LoopWatch(loop, trace=trace):
            await asyncio.sleep(0.01)
            loop.call_soon(_burn, 0.006)
            loop.call_soon(_burn, 0.0002)
            await asyncio.sleep(0.01)  # a few more turns after the long one
        return trace, type(getattr(loop, "_ready", None)).__name__ == "deque"

    trace, given_back = asyncio.run(run())
    assert given_back  # the loop has a plain ready queue again
    assert trace.busy_turns and trace.busy_turns[0] in trace.turns
    turn = trace.busy_turns[0]
    assert turn.cpu_s >= 0.006 and turn.wall_s >= turn.cpu_s * 0.99
    name, wall, cpu = turn.top[0]
    assert name == "_burn" and 0.006 <= cpu <= wall + 1e-4
    # The short one ran in the same turn, after it, and is kept with its own small time.
    assert turn.callbacks >= 2 and any(n == "_burn" and c < 0.003 for n, _, c in turn.top[1:])


def test_handles_are_named_by_what_they_call() -> None:
    async def job() -> None:
        await asyncio.sleep(0)

    async def run() -> tuple[str, str]:
        loop = asyncio.get_running_loop()
        handle = loop.call_soon(_burn, 0.0)
        task = loop.create_task(job())
        step = loop._ready[-1]  # type: ignore[attr-defined]
        await task
        return handle_name(handle), handle_name(step)

    plain, task_step = asyncio.run(run())
    assert plain == "_burn"
    assert task_step.startswith("task ") and "job" in task_step
