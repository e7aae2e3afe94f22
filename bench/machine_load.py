"""How busy the whole machine was during a measurement, beside the benchmark's own share.

A pause figure means little without it: on a shared machine other work takes the cores the
loop needs (the loop then waits in the run queue, ``bench.loop_watch``). Read from Linux's
``/proc/stat`` (all cores' time by kind) and ``/proc/loadavg``; elsewhere the figures are None.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class CpuTimes:
    """The machine's CPU time so far, summed over its cores [s]."""

    busy_s: float
    """Running anything: user, nice, system, interrupts."""
    steal_s: float
    """Taken by the hypervisor for other machines while this one wanted to run."""
    total_s: float
    """Everything, idle included."""
    loadavg_1m: float
    """The 1-minute load average at the reading."""


def read_cpu_times() -> CpuTimes | None:
    """The machine's CPU times now (None without /proc)."""
    try:
        with open("/proc/stat") as f:
            first = f.readline().split()
        with open("/proc/loadavg") as f:
            load = float(f.read().split()[0])
    except (OSError, IndexError, ValueError):
        return None
    if not first or first[0] != "cpu":
        return None
    ticks = [int(v) for v in first[1:9]]
    ticks += [0] * (8 - len(ticks))  # older kernels have fewer fields
    user, nice, system, _idle, _iowait, irq, softirq, steal = ticks
    hz = os.sysconf("SC_CLK_TCK")
    return CpuTimes(
        busy_s=(user + nice + system + irq + softirq) / hz,
        steal_s=steal / hz,
        total_s=sum(ticks) / hz,
        loadavg_1m=load,
    )


def machine_load(
    before: CpuTimes | None, after: CpuTimes | None, own_cpu_s: float, wall_s: float
) -> dict[str, float] | None:
    """Cores busy over the window, how many of them the benchmark's own processes
    (``own_cpu_s`` of CPU over ``wall_s``) account for, the rest (other work), the share
    the hypervisor stole, and the load average at the start. None without readings."""
    if before is None or after is None or wall_s <= 0:
        return None
    total = after.total_s - before.total_s
    busy_cores = (after.busy_s - before.busy_s) / wall_s
    own_cores = own_cpu_s / wall_s
    return {
        "loadavg_1m": before.loadavg_1m,
        "busy_cores": busy_cores,
        "bench_cores": own_cores,
        "other_cores": max(0.0, busy_cores - own_cores),
        "steal_percent": 100.0 * (after.steal_s - before.steal_s) / total if total > 0 else 0.0,
    }
