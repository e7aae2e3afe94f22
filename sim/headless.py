"""Headless runs of the emulated robot, as fast as the CPU allows: ``jimi sim`` and ``jimi bench
sim`` call ``run_sim`` and ``bench_sim``.

The boards are armed the way a host arms them, by encoded datagrams through
``Emulator.receive`` (CONFIG_WRITE, MOVE, COMMAND, and a HEARTBEAT every simulated second to
feed the watchdog), on the emulator's simulated clock. Telemetry goes to that host at the
configured 1 kHz and is dropped each simulated second, as a real host would consume it.

Every result is a plain dict of numbers, strings, booleans and dicts (``json.dumps`` ready).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any, Final, Literal

import mujoco
import numpy as np

from backend.hyposea import HypoSeaParams
from backend.robot.benchmark import step_samples_us
from backend.robot.scenario import Mount
from drivers.messages import (
    BoardConfig,
    Command,
    ConfigWrite,
    Heartbeat,
    InputMode,
    MsgType,
    Request,
)
from sim.emulator import Emulator, LocalHost
from sim.errors import ScenarioError
from sim.jimi_sea_plant import JimiSeaPlant
from sim.params import TrueParams
from sim.scenarios import ScenarioOptions, get_scenario

Mode = Literal["hold", "sine"]
#: The scenarios ``run_sim`` knows (the robot ones: they have a foot and a body pose).
ROBOT_SCENARIOS: Final = ("jimi", "boom", "stand")
#: The default +-30 rad rotor window covers the home pose but not the knee's range (17 x 2.6 rad).
_POSITION_WINDOW: Final = 50_000_000
#: A run blows up when a speed exceeds this [rad/s or m/s] (the rotors' no-load speed is 85).
_BLOWUP_SPEED: Final = 1e4
#: Extra spring deflection that gives the passive energy run something to exchange [rad].
_PASSIVE_KICK_RAD: Final = 0.3
#: Every how many steps the passive run samples its energy.
_ENERGY_EVERY: Final = 10


def _board_config(mode: Mode) -> BoardConfig:
    return replace(
        BoardConfig(),
        input_mode=InputMode.SINE_BOUNCE if mode == "sine" else InputMode.POSITION,
        min_position=-_POSITION_WINDOW,
        max_position=_POSITION_WINDOW,
        watchdog_ms=10_000,
    )


def arm_boards(emulator: Emulator, mode: Mode = "hold") -> LocalHost:
    """Arm every board holding its present rotor angle: POSITION ("hold"), or SINE_BOUNCE
    about it with the default 2 rad rotor amplitude (0.12 rad at the joint) at 1 Hz ("sine").

    Config first (the robot's rotor window, a 10 s watchdog), then MOVE and one COMMAND.
    Feed the watchdog with ``Heartbeat`` at least every 10 s of simulated time afterwards,
    through the returned host: its numbers must go on from the MOVE's (a new host starting
    from 1 would have its first datagrams refused as stale).
    """
    if mode not in ("hold", "sine"):
        raise ScenarioError(f"mode must be 'hold' or 'sine', got {mode!r}")
    host = LocalHost(emulator)
    config = _board_config(mode)
    for k in range(len(emulator.names)):
        target = emulator.firmwares[k].loop.position
        host.send(k, ConfigWrite(1, replace(config, desired_position=target)))
        host.send(k, Request(MsgType.MOVE, 2))
        host.send(k, Command(config.input_mode, target, 0.0, 0))
    host.drain()
    return host


def _robot_emulator(
    scenario: str, physics_hz: float, options: ScenarioOptions | None = None
) -> tuple[Emulator, JimiSeaPlant]:
    if scenario not in ROBOT_SCENARIOS:
        get_scenario(scenario)  # an unknown name gets the registry's error
        raise ScenarioError(f"run_sim runs the robot scenarios {ROBOT_SCENARIOS}, not {scenario!r}")
    emulator = Emulator(scenario, physics_hz=physics_hz, options=options)
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise ScenarioError(f"scenario {scenario!r} did not build a JimiSeaPlant")
    return emulator, plant


def _finite(values: list[float]) -> bool:
    return all(math.isfinite(v) and abs(v) < _BLOWUP_SPEED for v in values)


def run_sim(
    scenario: str,
    seconds: float,
    mode: Mode = "hold",
    physics_hz: float = 2000.0,
    *,
    stand_height_m: float | None = None,
) -> dict[str, Any]:
    """Run a robot scenario (``jimi``, ``boom``, ``stand``) headless for ``seconds``.

    The boards are armed at the home pose (``arm_boards``: "hold" or "sine"), then the
    emulator steps as fast as possible. ``stand_height_m`` clamps the stand's body at that
    hip height (``ScenarioOptions``). Returns::

        scenario, mode, seconds, physics_hz, steps
        wall_s, realtime_factor, step_us       # simulated / wall time; mean cost per step
        blew_up, warnings                      # non-finite or runaway state, MuJoCo warnings
        grf: {peak_n, mean_n, final_n, source} # vertical ground reaction force, as measured
                                               # by the force plate (stand) or the foot's
                                               # touch sensor (floor): source says which
        final: {knee_rad, hip_rad, body_x_m, body_z_m, body_pitch_rad, faults: {board: bits}}
        energy_drift: passive_energy_drift(scenario, seconds, physics_hz)
    """
    if not (math.isfinite(seconds) and 0.0 < seconds <= 3600.0):
        raise ScenarioError(f"seconds must lie in (0, 3600], got {seconds!r}")
    options = ScenarioOptions(stand_height_m=stand_height_m)
    emulator, plant = _robot_emulator(scenario, physics_hz, options)
    host = arm_boards(emulator, mode)
    steps = round(seconds / plant.dt)
    chunk = round(1.0 / plant.dt)  # one simulated second between heartbeats and drains
    step = emulator.step
    touch = plant.ground_reaction_n
    peak = total = f = 0.0
    blew_up = False
    done = 0
    spent = 0.0
    while done < steps and not blew_up:
        for k in range(len(emulator.names)):
            host.send(k, Heartbeat(hold=True))
        n = min(chunk, steps - done)
        start = time.perf_counter()
        for _ in range(n):
            step()
            f = touch()
            total += f
            if f > peak:
                peak = f
        spent += time.perf_counter() - start
        done += n
        host.drain()
        blew_up = not _finite(plant.data.qpos.tolist() + plant.data.qvel.tolist())
    warnings = plant.warnings()
    knee, hip = plant.joint_angles()
    pose = plant.body_pose()
    return {
        "scenario": scenario,
        "mode": mode,
        "seconds": done * plant.dt,
        "physics_hz": 1.0 / plant.dt,
        "steps": done,
        "wall_s": spent,
        "realtime_factor": done * plant.dt / spent if spent > 0 else math.inf,
        "step_us": spent / done * 1e6 if done else 0.0,
        "blew_up": blew_up or bool(warnings),
        "warnings": warnings,
        "grf": {
            "peak_n": peak,
            "mean_n": total / done if done else 0.0,
            "final_n": f,
            "source": "force_plate" if plant.scenario.mount is Mount.STAND else "foot_touch",
        },
        "final": {
            "knee_rad": knee,
            "hip_rad": hip,
            "body_x_m": pose.x_m,
            "body_z_m": pose.z_m,
            "body_pitch_rad": pose.pitch_rad,
            "faults": {fw.name: fw.faults for fw in emulator.firmwares},
        },
        "energy_drift": passive_energy_drift(scenario, seconds, physics_hz, options),
    }


def passive_energy_drift(
    scenario: str,
    seconds: float,
    physics_hz: float = 2000.0,
    options: ScenarioOptions | None = None,
) -> dict[str, float]:
    """Energy conservation of the elastic robot with its actuators off.

    A separate plant of the scenario with every damping zero (rotor friction; the links have
    none), both bridges open, no contacts and no joint limits (both dissipate), started at
    home with each spring 0.3 rad beyond its holding deflection so that springs, rotors and
    links trade energy. Gravity stays on for the stand (the leg swings as a sprung double
    pendulum) and is off for the floating mounts (jimi, boom), which with no floor would only
    fall, and free fall tests the integrator, not the coupling. Energy = potential + kinetic
    (links and rotors) + spring. Returns::

        initial_j, final_j, drift_j = final - initial,
        max_abs_dev_j = max |E - initial|, exchanged_j = max kinetic energy,
        relative = max_abs_dev_j / exchanged_j
    """
    spec = get_scenario(scenario)
    if scenario not in ROBOT_SCENARIOS:
        raise ScenarioError(f"no passive energy run for {spec.name!r}")
    lossless = TrueParams(hyposea=HypoSeaParams().with_overrides({"b_rotor_nms": 0.0}))
    plant = spec.plant(lossless, 1, physics_hz, options)
    if not isinstance(plant, JimiSeaPlant):
        raise ScenarioError(f"scenario {scenario!r} did not build a JimiSeaPlant")
    plant.model.opt.disableflags |= _disable_flags(plant.scenario.mount is not Mount.STAND)
    for k, q_e in enumerate(plant.deflections()):
        plant.set_deflection(k, q_e + _PASSIVE_KICK_RAD)
    e0 = plant.energy().total_j
    worst = 0.0
    kinetic = 0.0
    steps = round(seconds / plant.dt)
    for n in range(1, steps + 1):
        plant.step()
        if n % _ENERGY_EVERY == 0 or n == steps:
            e = plant.energy()
            worst = max(worst, abs(e.total_j - e0))
            kinetic = max(kinetic, e.kinetic_j)
    final = plant.energy().total_j
    return {
        "initial_j": e0,
        "final_j": final,
        "drift_j": final - e0,
        "max_abs_dev_j": worst,
        "exchanged_j": kinetic,
        "relative": worst / kinetic if kinetic > 0 else 0.0,
    }


def _disable_flags(no_gravity: bool) -> int:
    flags = int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    if no_gravity:
        flags |= int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    return flags


def bench_sim(seconds: float = 3.0, physics_hz: float = 2000.0) -> dict[str, Any]:
    """``jimi bench sim``: the ``jimi`` scenario's speed with firmware emulation, and pinocchio's
    cost per control step.

    Both boards are armed in POSITION hold and telemetry flows at 1 kHz to one host;
    ``realtime_factor`` is simulated over wall time for ``seconds`` of simulated time (target
    >= 10 on one core). ``pinocchio_us`` is the distribution of single steps of M, C v, g and
    the centroidal momentum (``backend.robot.benchmark.step_samples_us``). Returns exactly
    ``{"realtime_factor": float, "physics_hz": float, "pinocchio_us": {"p50": ..., "p99": ...}}``.
    """
    emulator, plant = _robot_emulator("jimi", physics_hz)
    host = arm_boards(emulator, "hold")
    steps = round(seconds / plant.dt)
    chunk = round(1.0 / plant.dt)
    step = emulator.step
    spent = 0.0
    done = 0
    while done < steps:
        for k in range(len(emulator.names)):
            host.send(k, Heartbeat(hold=True))
        n = min(chunk, steps - done)
        start = time.perf_counter()
        for _ in range(n):
            step()
        spent += time.perf_counter() - start
        done += n
        host.drain()
    samples = step_samples_us()
    p50, p99 = (float(x) for x in np.percentile(samples, [50.0, 99.0]))
    return {
        "realtime_factor": done * plant.dt / spent,
        "physics_hz": 1.0 / plant.dt,
        "pinocchio_us": {"p50": p50, "p99": p99},
    }
