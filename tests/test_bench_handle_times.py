"""bench.handle_times: the callbacks of a long loop turn are named with their own times."""

from __future__ import annotations

import asyncio
import time
import types
from collections import deque
from typing import Any

import pytest

import bench.handle_times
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


class _PostedDuringCopy(deque[Any]):
    """A ready queue to which another thread posts a callback while it is being copied."""

    def __iter__(self) -> Any:
        items = list(super().__iter__())
        self.append("posted")  # as call_soon_threadsafe would, between copy and swap
        return iter(items)


def test_a_callback_posted_while_the_queue_is_swapped_is_kept() -> None:
    loop = asyncio.new_event_loop()
    try:
        loop._ready = _PostedDuringCopy(["first"])  # type: ignore[attr-defined]
        trace = HandleTrace(loop)
        assert trace.install()
        ready = loop._ready  # type: ignore[attr-defined]
        assert type(ready).__name__ == "_TimedReady" and list(ready) == ["first", "posted"]
        ready.append("later")
        loop._ready = _PostedDuringCopy(ready)  # type: ignore[attr-defined]
        trace.remove()  # not a timed queue: left alone
        loop._ready = ready  # type: ignore[attr-defined]
        trace.remove()
        assert list(loop._ready) == ["first", "posted", "later"]  # type: ignore[attr-defined]
    finally:
        loop._ready = deque()  # type: ignore[attr-defined]
        loop.close()


def test_turns_past_the_bound_are_counted_and_a_restart_starts_afresh(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bench.handle_times, "MAX_TURNS", 1)
    loop = asyncio.new_event_loop()
    try:
        trace = HandleTrace(loop)
        assert trace.install()
        for cpu in (0.005, 0.0, 0.004, 0.003):  # three busy turns, one idle one, all long
            trace.polled()
            trace.ended(0.0, 0.01, cpu)
        trace.remove()
        assert len(trace.turns) == 1 and trace.dropped == 3
        assert len(trace.busy_turns) == 1 and trace.busy_dropped == 2
        assert trace.install()
        assert (trace.turns, trace.busy_turns, trace.dropped, trace.busy_dropped) == ([], [], 0, 0)
        trace.remove()
    finally:
        loop.close()


def test_a_trace_that_could_not_install_is_left_out() -> None:
    async def run() -> HandleTrace:
        loop = asyncio.get_running_loop()
        trace = HandleTrace(types.SimpleNamespace())  # type: ignore[arg-type]
        with LoopWatch(loop, trace=trace):
            loop.call_soon(_burn, 0.005)
            await asyncio.sleep(0.01)
        return trace

    trace = asyncio.run(run())
    assert trace.turns == [] and trace.busy_turns == []
