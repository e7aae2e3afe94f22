"""bench.jitter_probe: the probe sees what stops it, and its stalls are set beside the loop's
pauses by time."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from bench.flow import run_flow_bench
from bench.jitter_probe import JitterProbe, overlap_s, pauses_against_stalls, probe, report_from
from drivers.errors import DriverError


def test_overlap_counts_only_the_shared_time() -> None:
    stalls = [(1.0, 0.0015), (2.0, 0.0003), (2.001, 0.0002), (3.0, 0.003)]
    # A stall that began before the span reaches into it; one after it does not count.
    assert overlap_s(1.0005, 0.002, stalls) == pytest.approx(0.001)
    assert overlap_s(1.9995, 0.002, stalls) == pytest.approx(0.0005)
    assert overlap_s(3.0035, 0.001, stalls) == 0.0
    assert overlap_s(0.5, 0.1, stalls) == 0.0


def test_pauses_are_counted_against_the_stalls_they_share_time_with() -> None:
    stalls = [(1.0, 0.0015), (2.0, 0.0004), (3.0, 0.003)]
    pauses = [
        (0.9995, 0.0030, 0.0005),  # shares 1.5 ms with a long stall: 1.5 ms left, explained
        (1.9990, 0.0025, 0.0023),  # only a 0.4 ms stall: not with_stall; CPU 1.9 ms left
        (2.9990, 0.0060, 0.0010),  # shares 3 ms with a long stall, 3 ms left: not explained
        (5.0000, 0.0040, 0.0035),  # nothing of the machine's: the program's own
        (0.5000, 0.0015, 0.0000),  # not over 2 ms: not counted at all
    ]
    counts = pauses_against_stalls(pauses, stalls)
    assert counts == {
        "pauses": 4,
        "with_stall": 2,
        "explained": 1,
        "cpu_pauses": 2,
        "cpu_with_stall": 0,
        "cpu_explained": 1,
    }
    # The stalls' order does not matter.
    assert pauses_against_stalls(pauses, stalls[::-1]) == counts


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
        assert len(seen.stalls) + seen.stalls_dropped >= seen.over_1ms


def test_the_flow_bench_refuses_a_probe_it_does_not_have_before_starting_anything() -> None:
    with pytest.raises(DriverError, match="mode"):
        run_flow_bench(boards=1, seconds=0.1, probe="spin")
    with pytest.raises(DriverError, match="core"):
        run_flow_bench(boards=1, seconds=0.1, probe_on="both")
