"""bench.machine_load: how busy the machine was, beside the benchmark's own share."""

from __future__ import annotations

import os
import time

import pytest

from bench.machine_load import CpuTimes, machine_load, read_cpu_times


def test_the_window_splits_busy_cores_into_the_bench_and_the_rest() -> None:
    before = CpuTimes(busy_s=100.0, steal_s=5.0, total_s=400.0, loadavg_1m=1.5)
    # 10 s on 2 cores: 20 s in all, 15 s of it busy, 2 s stolen.
    after = CpuTimes(busy_s=115.0, steal_s=7.0, total_s=420.0, loadavg_1m=2.0)
    load = machine_load(before, after, own_cpu_s=6.0, wall_s=10.0)
    assert load == {
        "loadavg_1m": 1.5,
        "busy_cores": pytest.approx(1.5),
        "bench_cores": pytest.approx(0.6),
        "other_cores": pytest.approx(0.9),
        "steal_percent": pytest.approx(10.0),
    }
    # The bench's own CPU counted from its processes can exceed the machine's by rounding.
    assert machine_load(before, after, own_cpu_s=16.0, wall_s=10.0)["other_cores"] == 0.0  # type: ignore[index]
    assert machine_load(None, after, 1.0, 10.0) is None
    assert machine_load(before, after, 1.0, 0.0) is None


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs /proc/stat")
def test_a_spin_shows_as_busy_time_of_the_machine() -> None:
    before = read_cpu_times()
    end = time.thread_time() + 0.2
    while time.thread_time() < end:
        pass
    after = read_cpu_times()
    assert before is not None and after is not None
    # At least the 0.2 s this thread spun (the clock ticks in 10 ms), whatever else ran.
    assert after.busy_s - before.busy_s >= 0.18
    assert after.total_s - before.total_s >= after.busy_s - before.busy_s
    assert after.loadavg_1m >= 0.0 and after.steal_s >= before.steal_s
