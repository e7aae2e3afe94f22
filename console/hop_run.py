"""``jimi hop`` and ``jimi jump``: the balance controller on the emulated JIMI.

The controller (``backend.balance``) only ever sees what a real one would: decoded board
telemetry (link angle, spring deflection, rotor angle, board timestamps) and the emulated
motion-capture frames (``sim.mocap``), late and irregular. It answers with one POSITION
COMMAND per board per telemetry frame (the HypoSEA torque loop turns its torques into rotor
setpoints). The report is measured on the plant itself (``backend.balance.metrics``).

Two transports, the same controller: ``local`` steps the emulator in-process on its
simulated clock, every datagram encoded and decoded as on the wire (fast, deterministic);
``udp`` runs ``EmulatorServer`` in real time with a ``BoardClient`` per board and the motion
capture sent over loopback UDP.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Final

import mujoco

from backend.balance.controller import ControlOutput, HopController
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.metrics import HopRecorder
from backend.balance.state import JointSample, MocapSample, Phase
from backend.hyposea import HypoSeaParams, spring_energy, spring_torque
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from console.errors import ConsoleError
from drivers.messages import COUNTS_PER_RAD, BoardConfig, Command, InputMode, Telemetry
from drivers.protocol import decode
from sim.emulator import Emulator, LocalHost
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapSettings, MocapStream, decode_mocap
from sim.params import TrueParams

SCENARIOS: Final = ("jimi", "boom")
TRANSPORTS: Final = ("local", "udp")
#: The plant counts as fallen when the hip axis is this low (it stands at 0.54 m).
FALLEN_HIP_Z_M: Final = 0.3
_POSITION: Final = int(InputMode.POSITION)
#: Spring pretension of both HypoSEAs when hopping (the HypoSEA-v2 allows 0 to 20 mm).
HOP_PRETENSION_M: Final = 0.020


class HopRunError(ConsoleError):
    """A hop or jump run was asked for something it cannot do."""

    def __init__(self, message: str) -> None:
        super().__init__("HOP_RUN", message)


def hop_board_config(position: int) -> BoardConfig:
    """POSITION mode with a stiff rotor loop (the spring is the compliance) at 1 kHz telemetry.

    P = 1e6: 0.01 rad of rotor error asks for the full bus; the current limiter then holds
    12 A (61 Nm at the joint). The 200 ms watchdog stops the robot if the host goes quiet.
    """
    return replace(
        BoardConfig(),
        input_mode=InputMode.POSITION,
        bcast_period=2,
        min_position=-50_000_000,
        max_position=50_000_000,
        pos_p_gain=1_000_000,
        pos_d_gain=0,
        desired_position=position,
        watchdog_ms=200,
        stall_ms=2_000,
    )


def joint_sample(t: Telemetry, timestamp_us: int) -> JointSample:
    """A decoded telemetry frame as the controller's joint sample."""
    return JointSample(
        timestamp_us * 1e-6,
        t.twin_pos / COUNTS_PER_RAD,
        t.deflection / COUNTS_PER_RAD,
        t.position / COUNTS_PER_RAD,
    )


def _check(scenario: str, seconds: float) -> None:
    if scenario not in SCENARIOS:
        raise HopRunError(f"--scenario must be one of {SCENARIOS}, got {scenario!r}")
    if not (math.isfinite(seconds) and 1.0 <= seconds <= 600.0):
        raise HopRunError(f"--seconds must lie in [1, 600], got {seconds!r}")


class _Truth:
    """Reads the plant for the report (never for the controller)."""

    def __init__(self, emulator: Emulator, plant: JimiSeaPlant, recorder: HopRecorder) -> None:
        self.emulator = emulator
        self.plant = plant
        self.recorder = recorder
        self._body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "body"))
        p = plant.params.hyposea
        self._k, self._r, self._p = p.spring_k_n_per_m, p.spring_r_m, p.pretension_m
        self._kt = p.k_t_nm_per_a

    def record(self) -> float:
        """One sample; returns the hip axis height."""
        plant = self.plant
        knee_e, hip_e = plant.deflections()
        s_knee, s_hip = plant.sense(KNEE), plant.sense(HIP)
        p_elec = 0.0
        for board, s in ((KNEE, s_knee), (HIP, s_hip)):
            loop = self.emulator.firmwares[board].loop
            p_elec += loop.pwm * 1e-4 * s.v_bus_v * s.current_a
        pose = plant.body_pose()
        k, r, p = self._k, self._r, self._p
        self.recorder.add(
            t=plant.time_s,
            grf_z=plant.foot_normal_force(),
            body_x=pose.x_m,
            com_z=float(plant.data.subtree_com[self._body][2]),
            tau_hip=spring_torque(hip_e, k, r, p),
            tau_knee=spring_torque(knee_e, k, r, p),
            w_hip=s_hip.w_l_rad_s,
            w_knee=s_knee.w_l_rad_s,
            q_e_hip=hip_e,
            q_e_knee=knee_e,
            p_elec=p_elec,
            p_rotor=self._kt
            * (s_knee.current_a * s_knee.w_r_rad_s + s_hip.current_a * s_hip.w_r_rad_s),
            e_spring=spring_energy(knee_e, k, r, p) + spring_energy(hip_e, k, r, p),
        )
        return pose.z_m


def hop_params() -> TrueParams:
    """The plant for hopping: both HypoSEAs with their springs at the full 20 mm pretension.

    The hypocycloid is soft near zero deflection (2 r K_e p: 15 Nm/rad at the default 10 mm,
    30 at 20 mm); a touchdown loads the knee from zero in a few milliseconds, faster than a
    rotor limited to about 5 rad/s at the joint can wind it, so the stiffer start matters.
    """
    return TrueParams(hyposea=HypoSeaParams(pretension_m=HOP_PRETENSION_M))


def _controller(plant: JimiSeaPlant, command: HopCommand, gait: GaitParams | None) -> HopController:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), plant.scenario)
    # The controller's belief of the springs is the plant's truth here (no identification).
    return HopController(dyn, sea=plant.params.hyposea, command=command, gait=gait)


def run_local(
    scenario: str = "jimi",
    seconds: float = 10.0,
    command: HopCommand | None = None,
    *,
    gait: GaitParams | None = None,
    seed: int = 0,
    mocap: MocapSettings | None = None,
    params: TrueParams | None = None,
    on_tick: Callable[[ControlOutput, JimiSeaPlant], None] | None = None,
) -> dict[str, Any]:
    """Hop in-process on the emulator's simulated clock; returns the report (JSON-ready).

    ``on_tick(output, plant)`` is called after every controller tick (tests and plots).
    """
    _check(scenario, seconds)
    command = command or HopCommand()
    emulator = Emulator(scenario, params=params or hop_params())
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise HopRunError(f"scenario {scenario!r} did not build the robot")
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, hop_board_config(fw.loop.position))
    host.drain()
    ctrl = _controller(plant, command, gait)
    stream = MocapStream(plant.body_pose, mocap or MocapSettings(seed=seed))
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=ctrl.dyn.total_mass_kg)
    truth = _Truth(emulator, plant, recorder)
    clock = emulator.clock
    names = emulator.names
    frames: list[tuple[int, Telemetry] | None] = [None, None]
    pending: list[MocapSample] = []
    fell = False
    for n in range(round(seconds / plant.dt)):
        emulator.step()
        for data in stream.poll(clock.monotonic_ns()):
            pending.append(decode_mocap(data)[1])
        fresh = False
        for k, name in enumerate(names):
            for data, _addr in emulator.outbox(name):
                packet = decode(data, from_board=True)
                if isinstance(packet.message, Telemetry):
                    frames[k] = (packet.timestamp_us, packet.message)
                    fresh = True
        knee_f, hip_f = frames[KNEE], frames[HIP]
        if fresh and knee_f is not None and hip_f is not None:
            out = ctrl.update(
                joint_sample(hip_f[1], hip_f[0]), joint_sample(knee_f[1], knee_f[0]), pending
            )
            pending = []
            if on_tick is not None:
                on_tick(out, plant)
            hip_counts, knee_counts = out.rotor_counts_hip_knee
            host.send(KNEE, Command(_POSITION, knee_counts, 0.0, 0))
            host.send(HIP, Command(_POSITION, hip_counts, 0.0, 0))
            if out.phase is Phase.FALLEN:
                fell = True
        if n % 2 == 1 and truth.record() < FALLEN_HIP_Z_M:
            fell = True
        if fell or any(fw.faults for fw in emulator.firmwares):
            fell = True
            break
    report = recorder.summary(fell=fell, spring_r_m=plant.params.hyposea.spring_r_m)
    report.update(_context(scenario, "local", command, ctrl, emulator, stream))
    return report


def _context(
    scenario: str,
    transport: str,
    command: HopCommand,
    ctrl: HopController,
    emulator: Emulator,
    stream: MocapStream,
) -> dict[str, Any]:
    est = ctrl.estimator.counters()
    lat = sorted(stream.latencies_s)
    return {
        "scenario": scenario,
        "transport": transport,
        "seconds": emulator.plant.time_s,
        "command": {"speed_mps": command.speed_mps, "hop_height_m": command.hop_height_m},
        "formula_peak_grf_bw_planned": ctrl.formula_peak_n / (ctrl.dyn.total_mass_kg * 9.81),
        "faults": {fw.name: fw.faults for fw in emulator.firmwares},
        "mocap": {
            "fused": est.fused,
            "dropped_old": est.too_old,
            "latency_ms": {
                "p50": 1e3 * lat[len(lat) // 2] if lat else 0.0,
                "max": 1e3 * lat[-1] if lat else 0.0,
            },
        },
    }
