"""``jimi bench control``: the cost of one control tick of every controller.

A tick is ``backend.control.stand.StandLoop.step``: sensing from the two telemetry frames,
the task's reference (inverse kinematics for the joint laws on foot tasks), the control law
with its pinocchio calls, and the HypoSEA torque loop to the two board COMMANDs. Each
controller runs its first task on the headless stand emulator, whose frames feed the ticks;
only the tick is timed (``perf_counter_ns`` per tick, and the thread's CPU time over all:
on a shared machine the CPU time is the steadier figure).
The target is 100 us, so that every controller runs at 1 kHz beside the observers.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any, Final

import numpy as np

from backend.control.controllers import CONTROLLERS, controller_tasks
from backend.control.errors import ControlError
from backend.control.stand import StandLoop
from console.stand_run import PHYSICS_HZ, RUN_CONFIG
from drivers.messages import Heartbeat
from sim.emulator import Emulator, LocalHost

TARGET_US: Final = 100.0
#: Simulated time per controller at least [s] (1 kHz ticks).
MIN_SECONDS: Final = 0.2


def _first_task(name: str) -> str:
    return sorted(t.value for t in controller_tasks(name))[0]


def _bench_one(name: str, seconds: float) -> tuple[list[int], float]:
    """Tick durations [ns] and the thread CPU time of all ticks [s] of one controller."""
    emulator = Emulator("stand", physics_hz=PHYSICS_HZ)
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, replace(RUN_CONFIG, desired_position=fw.loop.position))
    host.drain()
    knee_fw, hip_fw = emulator.firmwares
    loop = StandLoop(name, _first_task(name), emulator.params.hyposea,
                     hip_fw.telemetry(), knee_fw.telemetry())  # fmt: skip
    steps = round(RUN_CONFIG.bcast_period * 0.5e-3 * PHYSICS_HZ)
    durations: list[int] = []
    cpu = 0.0
    for k in range(round(seconds * 1000)):
        for _ in range(steps):
            emulator.step()
        host.drain()
        hip, knee = hip_fw.telemetry(), knee_fw.telemetry()
        stamp = emulator.steps * emulator.dt_ns // 1000
        c0, t0 = time.thread_time(), time.perf_counter_ns()
        out = loop.step(hip, knee, stamp)
        durations.append(time.perf_counter_ns() - t0)
        cpu += time.thread_time() - c0
        host.send(1, out.hip)
        host.send(0, out.knee)
        if k % 100 == 0:
            host.send(0, Heartbeat(hold=True))
            host.send(1, Heartbeat(hold=True))
    return durations, cpu


def run_control_bench(seconds: float = 5.0) -> dict[str, Any]:
    """Tick cost of every controller: ``tick_us: {name: {p50, p99}}`` and CPU per tick.

    ``seconds`` is shared out among the controllers (at least ``MIN_SECONDS`` each).
    """
    if not (math.isfinite(seconds) and 0.0 < seconds <= 600.0):
        raise ControlError(f"seconds must lie in (0, 600], got {seconds!r}")
    per = max(MIN_SECONDS, seconds / len(CONTROLLERS))
    tick_us: dict[str, dict[str, float]] = {}
    cpu_us: dict[str, float] = {}
    tasks: dict[str, str] = {}
    for name in CONTROLLERS:
        durations, cpu = _bench_one(name, per)
        d = np.array(durations) / 1000.0
        tick_us[name] = {"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99))}
        cpu_us[name] = cpu / len(durations) * 1e6
        tasks[name] = _first_task(name)
    worst = max(v["p50"] for v in tick_us.values())
    return {
        "tick_us": tick_us,
        "cpu_tick_mean_us": cpu_us,
        "task": tasks,
        "seconds_per_controller": per,
        "target_us": TARGET_US,
        "worst_p50_us": worst,
        "all_under_target_p50": worst < TARGET_US,
    }
