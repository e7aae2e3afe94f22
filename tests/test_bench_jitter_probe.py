"""bench.jitter_probe: the probe sees what stops it, and its stalls are set beside the loop's
pauses by time."""

from __future__ import annotations

import asyncio
import gc
import os
import sys
import threading
import time

import pytest

import bench.flow
import bench.jitter_probe
from bench.flow import _against_probe, _machine, run_flow_bench
from bench.jitter_probe import (
    STALL_S,
    JitterProbe,
    overlap_s,
    pauses_against_stalls,
    probe,
    report_from,
)
from bench.loop_watch import LoopWatch
from drivers.errors import DriverError


def test_overlap_counts_only_the_shared_time() -> None:
    stalls = [(1.0, 0.0015), (2.0, 0.0003), (2.001, 0.0002), (3.0, 0.003)]
    # A stall that began before the span reaches into it; one after it does not count.
    assert overlap_s(1.0005, 0.002, stalls) == pytest.approx(0.001)
    assert overlap_s(1.9995, 0.002, stalls) == pytest.approx(0.0005)
    assert overlap_s(3.0035, 0.001, stalls) == 0.0
    assert overlap_s(0.5, 0.1, stalls) == 0.0


def test_pauses_are_counted_against_the_stalls_they_share_time_with() -> None:
    stalls = [(1.0, 0.0015), (2.0, 0.0004), (2.0006, 0.0008), (3.0, 0.003), (4.0, 0.002)]
    pauses = [
        (0.9995, 0.0030, 0.0005),  # shares 1.5 ms with a long stall: 1.5 ms left, explained
        # Only stalls under 1 ms (1.2 ms together): not with_stall, and they explain nothing,
        # though its wall and CPU less their time would be under 2 ms.
        (1.9990, 0.0025, 0.0023),
        (2.9990, 0.0060, 0.0010),  # shares 3 ms with a long stall, 3 ms left: not explained
        (3.9995, 0.0035, 0.0030),  # shares 2 ms: wall 1.5 ms and CPU 1.0 ms left, explained
        (5.0000, 0.0040, 0.0035),  # nothing of the machine's: the program's own
        (0.5000, 0.0015, 0.0000),  # not over 2 ms: not counted at all
    ]
    counts = pauses_against_stalls(pauses, stalls)
    assert counts == {
        "pauses": 5,
        "with_stall": 3,
        "explained": 2,
        "cpu_pauses": 3,
        "cpu_with_stall": 1,
        "cpu_explained": 1,
    }
    # The stalls' order does not matter.
    assert pauses_against_stalls(pauses, stalls[::-1]) == counts
    # Past the probe's list (its first dropped stall at 3.5 s) the pauses are not counted.
    assert pauses_against_stalls(pauses, stalls, until=3.5) == {
        "pauses": 3,
        "with_stall": 2,
        "explained": 1,
        "cpu_pauses": 1,
        "cpu_with_stall": 0,
        "cpu_explained": 0,
    }


def test_the_sleeping_probe_reports_what_held_it_up() -> None:
    # A thread that holds the GIL stops the probe (in a thread here) as a busy core would.
    hold_s, switch = 0.1, sys.getswitchinterval()
    start = time.monotonic() + 0.05
    end = start + 0.4
    out: dict[str, object] = {}
    worker = threading.Thread(
        target=lambda: out.update(probe("sleep", 0.0005, start, end, realtime=False))
    )
    worker.start()
    time.sleep(start + 0.1 - time.monotonic())
    sys.setswitchinterval(0.05)  # the holder keeps the GIL 50 ms at a time
    try:
        held = time.monotonic()
        while time.monotonic() < held + hold_s:
            pass
        released = time.monotonic()
    finally:
        sys.setswitchinterval(switch)
    worker.join(5.0)
    # The probe leaves this process's collector as it found it.
    assert gc.isenabled()
    seen = report_from(out)
    assert seen.mode == "sleep" and not seen.realtime
    assert seen.longest_stall_s > 0.01 and seen.over_2ms >= 1 and seen.over_1ms >= seen.over_2ms
    assert 100 < seen.samples <= 0.4 / 0.0005
    # The probe ran only when the holder let go of the GIL (every 50 ms): its stalls cover
    # most of the hold (a loaded machine may add stalls of its own elsewhere).
    assert overlap_s(held, released - held, sorted(seen.stalls)) > 0.6 * hold_s
    counts = pauses_against_stalls([(held, released - held, 0.0)], list(seen.stalls))
    assert counts["with_stall"] == 1


def test_the_probe_process_reports_its_window_and_refuses_a_bad_mode() -> None:
    with pytest.raises(DriverError, match="sleep"):
        JitterProbe("spin")
    with pytest.raises(DriverError, match="period"):
        JitterProbe("sleep", period_s=1.0)
    for mode in ("sleep", "busy"):
        child = JitterProbe(mode)
        try:
            now = time.monotonic()
            child.begin(now, now + 0.2)
            seen = child.report()
        finally:
            child.end()
        assert seen.mode == mode and seen.samples > 50
        assert 0 < seen.late_p50_s <= seen.late_p99_s <= seen.longest_stall_s
        # The listed stalls are the ones over STALL_S, in the window.
        assert seen.stalls_dropped == 0 and seen.first_dropped is None
        assert all(now <= b < now + 0.2 and d > STALL_S for b, d in seen.stalls)
        if seen.longest_stall_s > STALL_S:
            assert max(d for _, d in seen.stalls) == seen.longest_stall_s


def test_a_start_already_past_is_not_a_stall() -> None:
    # The window's start is 50 ms gone when the probe reads it: its grid starts from now.
    called = time.monotonic()
    record = probe("sleep", 0.0005, called - 0.05, called + 0.1, realtime=False)
    assert gc.isenabled()
    seen = report_from(record)
    assert seen.samples > 20
    assert all(began >= called for began, _ in seen.stalls)


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="no scheduling policies here")
def test_the_probe_leaves_its_real_time_priority_when_its_window_ends() -> None:
    """Its report is built after the window at an ordinary priority: at SCHED_FIFO that work
    held the loop's core for 18-25 ms, read as the bench's longest pause."""
    seen: dict[str, object] = {}

    def run() -> None:  # a thread of its own: the policy is the calling thread's
        now = time.monotonic()
        seen.update(probe("sleep", 0.0005, now, now + 0.05))
        seen["policy"] = os.sched_getscheduler(0)

    thread = threading.Thread(target=run)
    thread.start()
    thread.join(5.0)
    assert not thread.is_alive() and "policy" in seen, "the probe did not finish its window"
    if seen["realtime"] is False:
        pytest.skip("SCHED_FIFO is not allowed here, so the probe never had it")
    assert seen["policy"] == os.SCHED_OTHER


def test_without_real_time_priority_the_probe_explains_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError("not allowed")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    now = time.monotonic()
    seen = report_from(probe("sleep", 0.0005, now, now + 0.05))
    assert seen.realtime is False
    loop = asyncio.new_event_loop()
    try:
        keys = _against_probe(seen, LoopWatch(loop), 0.0, now)
    finally:
        loop.close()
    assert keys["probe_realtime"] is False and keys["loop_pauses_timed"] == 0
    for key in (
        "loop_pauses_with_probe_stall",
        "loop_pauses_explained_by_probe",
        "loop_cpu_pauses_with_probe_stall",
        "loop_cpu_pauses_explained_by_probe",
    ):
        assert keys[key] is None
    # No /proc/stat: the probe's keys alone; with no probe either, no machine block at all.
    assert _machine(None, keys) == keys and _machine(None, {}) is None


def test_a_full_stall_list_says_when_it_filled(monkeypatch: pytest.MonkeyPatch) -> None:
    # Every wake-up counts as a stall, and the list holds three.
    monkeypatch.setattr(bench.jitter_probe, "STALL_S", 0.0)
    monkeypatch.setattr(bench.jitter_probe, "MAX_STALLS", 3)
    now = time.monotonic()
    seen = report_from(probe("sleep", 0.0005, now, now + 0.02, realtime=False))
    assert len(seen.stalls) == 3 and 0 < seen.stalls_dropped <= seen.samples - 3
    assert seen.first_dropped is not None and seen.first_dropped > seen.stalls[-1][0]
    loop = asyncio.new_event_loop()
    try:
        keys = _against_probe(seen, LoopWatch(loop), 0.0, now)
    finally:
        loop.close()
    assert keys["probe_stalls_listed_s"] == pytest.approx(seen.first_dropped - now)


def test_a_probe_that_cannot_start_is_a_driver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "executable", "/nonexistent/python")
    with pytest.raises(DriverError, match="cannot start the jitter probe"):
        JitterProbe("sleep")


def test_the_flow_bench_refuses_a_probe_it_does_not_have_before_starting_anything(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def started(*_: object) -> None:
        raise AssertionError("the emulator was started")

    monkeypatch.setattr(bench.flow, "start_emulator", started)
    with pytest.raises(DriverError, match="mode"):
        run_flow_bench(boards=1, seconds=0.1, probe="spin")
    with pytest.raises(DriverError, match="period"):
        run_flow_bench(boards=1, seconds=0.1, probe_period_s=0.05)
    with pytest.raises(DriverError, match="core"):
        run_flow_bench(boards=1, seconds=0.1, probe_on="both")
    with pytest.raises(DriverError, match="affinity"):
        run_flow_bench(boards=1, seconds=0.1, probe_on="loop", affinity=False)


def test_an_error_in_the_measured_run_stops_the_probe_and_the_emulator(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pids: list[int] = []

    async def fails(*args: object) -> dict[str, object]:
        # _measure's arguments: the emulator's pid fifth, the probe sixth.
        emulator_pid, child = args[4], args[5]
        assert isinstance(emulator_pid, int) and isinstance(child, JitterProbe)
        pids.extend((emulator_pid, child.pid))
        raise RuntimeError("broken mid-run")

    monkeypatch.setattr(bench.flow, "_measure", fails)
    with pytest.raises(RuntimeError, match="mid-run"):
        run_flow_bench(boards=1, seconds=0.5)
    assert len(pids) == 2
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
