"""``jimi bench control``: the cost of one control tick of every controller.

A tick is ``backend.control.stand.StandLoop.step``: sensing from the two telemetry frames,
the task's reference (inverse kinematics for the joint laws on foot tasks), the control law
with its pinocchio calls, and the HypoSEA torque loop to the two board COMMANDs. Each
controller runs its first task on a headless stand emulator of its own, whose frames feed
its ticks; only the tick is timed, by the wall clock (``perf_counter_ns``) and by the
thread's CPU time (``thread_time_ns``), each per tick.

The controllers are timed interleaved: every round runs each of them for a slice of
``SLICE_TICKS`` timed ticks (after ``WARM_TICKS`` untimed ones), in a shuffled order, so a
change in the machine's load (other work, the hypervisor's steal) lands on all of them alike
instead of on whichever ran at that moment. The machine's load over the run is reported
beside the figures (``machine``).
The target is 100 us, so that every controller runs at 1 kHz beside the observers.
"""

from __future__ import annotations

import gc
import math
import random
import resource
import time
from dataclasses import replace
from typing import Any, Final

import numpy as np

from backend.control.controllers import CONTROLLERS, controller_tasks
from backend.control.errors import ControlError
from backend.control.stand import StandLoop
from bench.machine_load import machine_load, read_cpu_times
from console.stand_run import PHYSICS_HZ, RUN_CONFIG
from drivers.messages import Heartbeat
from sim.emulator import Emulator, LocalHost

TARGET_US: Final = 100.0
#: Simulated time per controller at least [s] (1 kHz ticks).
MIN_SECONDS: Final = 0.2
#: Ticks a controller runs in one round before the next one's turn (50 ms of its task).
SLICE_TICKS: Final = 50
#: Ticks run untimed at the start of each slice. The first ticks after another
#: controller's slice find the caches full of its data (1.3-1.6x the CPU of the ticks after,
#: measured), a cost of the bench's switching that a robot running one controller never pays;
#: one tick in 50 would land in the p99.
WARM_TICKS: Final = 2
#: Seed of the rounds' shuffled orders (the same orders on every run).
ORDER_SEED: Final = 7
#: Whose context switches are counted around each tick: this thread's where Linux tells.
_RUSAGE_WHO: Final = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)


def _first_task(name: str) -> str:
    return sorted(t.value for t in controller_tasks(name))[0]


class _Rig:
    """One controller on its own headless stand: ticks it and keeps each tick's cost."""

    __slots__ = ("collected", "cpu_ns", "emulator", "hip_fw", "host", "knee_fw", "loop",
                 "steps", "switched", "ticks", "wall_ns")  # fmt: skip

    def __init__(self, name: str) -> None:
        self.emulator = Emulator("stand", physics_hz=PHYSICS_HZ)
        self.host = LocalHost(self.emulator)
        for k, fw in enumerate(self.emulator.firmwares):
            self.host.arm(k, replace(RUN_CONFIG, desired_position=fw.loop.position))
        self.host.drain()
        self.knee_fw, self.hip_fw = self.emulator.firmwares
        self.loop = StandLoop(name, _first_task(name), self.emulator.params.hyposea,
                              self.hip_fw.telemetry(), self.knee_fw.telemetry())  # fmt: skip
        self.steps = round(RUN_CONFIG.bcast_period * 0.5e-3 * PHYSICS_HZ)
        self.ticks = 0
        self.wall_ns: list[int] = []
        self.cpu_ns: list[int] = []
        self.switched: list[bool] = []
        """Per timed tick: the kernel switched the thread out during it (another process
        took the core, which also shows in the CPU time: the caches are cold after)."""
        self.collected = 0
        """The collector's runs that began inside a timed tick."""

    def run(self, ticks: int, warm: int, collections: list[int]) -> None:
        """``warm`` untimed ticks, then ``ticks`` timed ones; the plant steps between them
        (untimed). ``collections[0]``: the collector's runs so far (a ``gc.callbacks``
        counter), for those that began inside the timed ticks (``collected``)."""
        runs = collections
        emulator, host, hip_fw, knee_fw = self.emulator, self.host, self.hip_fw, self.knee_fw
        step, wall, cpu, switched = self.loop.step, self.wall_ns, self.cpu_ns, self.switched
        rusage = resource.getrusage
        for k in range(warm + ticks):
            for _ in range(self.steps):
                emulator.step()
            host.drain()
            hip, knee = hip_fw.telemetry(), knee_fw.telemetry()
            stamp = emulator.steps * emulator.dt_ns // 1000
            r0, g0 = rusage(_RUSAGE_WHO), runs[0]
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            out = step(hip, knee, stamp)
            t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
            g1 = runs[0]
            r1 = rusage(_RUSAGE_WHO)
            if k >= warm:
                self.collected += g1 - g0
                wall.append(t1 - t0)
                cpu.append(c1 - c0)
                switched.append(r1.ru_nivcsw + r1.ru_nvcsw != r0.ru_nivcsw + r0.ru_nvcsw)
            host.send(1, out.hip)
            host.send(0, out.knee)
            if self.ticks % 100 == 0:
                host.send(0, Heartbeat(hold=True))
                host.send(1, Heartbeat(hold=True))
            self.ticks += 1


def _quantiles_us(ns: list[int]) -> dict[str, float]:
    d = np.array(ns, dtype=np.float64) / 1000.0
    return {"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99))}


def run_control_bench(seconds: float = 5.0) -> dict[str, Any]:
    """Tick cost of every controller: ``tick_us: {name: {p50, p99}}`` (wall clock),
    ``cpu_tick_us`` (the same of the thread's CPU time), the CPU per tick on average, the
    ticks during which the thread was switched out (``switched_ticks``) and the wall clock
    of the others (``unswitched_tick_us``, None for a controller whose every tick was
    switched; ``unswitched_ticks`` how many), the collector's runs that began inside timed
    ticks (``gc_collections``), and the machine's load over the run.

    ``seconds`` of simulated time (1 kHz ticks) are shared out among the controllers (at
    least ``MIN_SECONDS`` each), run in rounds of ``SLICE_TICKS`` timed ticks, each slice
    after ``WARM_TICKS`` untimed ones.
    """
    if not (math.isfinite(seconds) and 0.0 < seconds <= 600.0):
        raise ControlError(f"seconds must lie in (0, 600], got {seconds!r}")
    per = max(MIN_SECONDS, seconds / len(CONTROLLERS))
    ticks = round(per * 1000)
    rigs = {name: _Rig(name) for name in CONTROLLERS}
    order = list(rigs)
    shuffle = random.Random(ORDER_SEED).shuffle
    collections = [0]

    def count(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            collections[0] += 1

    machine0 = read_cpu_times()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    gc.callbacks.append(count)
    try:
        for start in range(0, ticks, SLICE_TICKS):
            shuffle(order)
            for name in order:
                rigs[name].run(min(SLICE_TICKS, ticks - start), WARM_TICKS, collections)
    finally:
        gc.callbacks.remove(count)
    cpu1, wall1 = time.process_time(), time.perf_counter()
    machine1 = read_cpu_times()

    tick_us = {name: _quantiles_us(rig.wall_ns) for name, rig in rigs.items()}
    # The ticks no other process interrupted: what the tick costs on a quiet core (None
    # where every tick was switched out: there is no such figure then).
    kept = {
        name: [w for w, s in zip(rig.wall_ns, rig.switched, strict=True) if not s]
        for name, rig in rigs.items()
    }
    unswitched_us = {name: _quantiles_us(wall) if wall else None for name, wall in kept.items()}
    unswitched_p99 = [v["p99"] for v in unswitched_us.values() if v is not None]
    cpu_us = {name: _quantiles_us(rig.cpu_ns) for name, rig in rigs.items()}
    cpu_mean = {name: sum(rig.cpu_ns) / len(rig.cpu_ns) / 1000.0 for name, rig in rigs.items()}
    worst = max(v["p50"] for v in tick_us.values())
    worst99 = max(v["p99"] for v in tick_us.values())
    return {
        "tick_us": tick_us,
        "cpu_tick_us": cpu_us,
        "cpu_tick_mean_us": cpu_mean,
        "switched_ticks": {name: sum(rig.switched) for name, rig in rigs.items()},
        "unswitched_tick_us": unswitched_us,
        "unswitched_ticks": {name: len(wall) for name, wall in kept.items()},
        "worst_unswitched_p99_us": max(unswitched_p99) if unswitched_p99 else None,
        "task": {name: _first_task(name) for name in rigs},
        "seconds_per_controller": per,
        "ticks_per_controller": ticks,
        # Timed and warm ticks: what each controller ran (the warm ones are not timed).
        "ticks_run_per_controller": ticks + WARM_TICKS * math.ceil(ticks / SLICE_TICKS),
        "slice_ticks": SLICE_TICKS,
        "warm_ticks_per_slice": WARM_TICKS,
        "rounds": math.ceil(ticks / SLICE_TICKS),
        "target_us": TARGET_US,
        "worst_p50_us": worst,
        "worst_p99_us": worst99,
        "worst_cpu_p50_us": max(v["p50"] for v in cpu_us.values()),
        "worst_cpu_p99_us": max(v["p99"] for v in cpu_us.values()),
        "all_under_target_p50": worst < TARGET_US,
        "all_under_target_p99": worst99 < TARGET_US,
        "gc_collections": sum(rig.collected for rig in rigs.values()),
        "machine": machine_load(machine0, machine1, cpu1 - cpu0, wall1 - wall0),
    }
