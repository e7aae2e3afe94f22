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

import argparse
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Final, Protocol

import mujoco
import numpy as np
import numpy.typing as npt

from backend.balance.controller import FALLEN_PITCH_RAD, ControlOutput, HopController
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.jump import JumpController, JumpParams
from backend.balance.metrics import CONTACT_N, HopRecorder, debounced_contact
from backend.balance.state import JointSample, MocapSample, Phase
from backend.hyposea import (
    HypoSeaParams,
    motor_current_mean,
    rotor_joint_speed_rad_s,
    spring_energy,
    spring_torque,
)
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from console.hop_setup import (
    SCENARIOS,
    HopRunError,
    check_run,
    hop_board_config,
    hop_controller,
    hop_params,
    joint_sample,
)
from console.jump_report import after_landing
from drivers.errors import JimiError
from drivers.messages import Command, InputMode, Telemetry
from drivers.protocol import decode
from sim import motors
from sim.emulator import Emulator, LocalHost
from sim.errors import SimError
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapSettings, MocapStream, decode_mocap
from sim.motors import MOTORS, PANEL, Motor
from sim.params import TrueParams

TRANSPORTS: Final = ("local", "udp")
#: The plant counts as fallen when the hip axis is this low (it stands at 0.54 m).
FALLEN_HIP_Z_M: Final = 0.3
_POSITION: Final = int(InputMode.POSITION)
#: A jump that ends in hopping goes on hopping this long after the jump's 2 s [s].
JUMP_HOP_S: Final = 2.0
#: ``jimi hop``'s push defaults: when it begins and how long it lasts [s].
_PUSH_AT_S: Final = 10.0
_PUSH_S: Final = 0.1


def tumbled(pitch_rad: npt.ArrayLike) -> bool:
    """Whether the plant's body pitched beyond the hop controller's guard (``FALLEN_PITCH_RAD``,
    either way) at any sample: a fall wherever the hip is. The free robot's jump tumbled onto
    its front (2.8 rad) with the hip above ``FALLEN_HIP_Z_M`` and was reported as landed."""
    return bool(np.any(np.abs(np.asarray(pitch_rad, dtype=np.float64)) > FALLEN_PITCH_RAD))


class PlantTruth:
    """Reads the plant for the report (never for the controller)."""

    def __init__(self, emulator: Emulator, plant: JimiSeaPlant, recorder: HopRecorder) -> None:
        self.emulator = emulator
        self.plant = plant
        self.recorder = recorder
        self._body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "body"))
        self._foot = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_SITE, "foot"))
        p = plant.params.hyposea
        self._k, self._r, self._p = p.spring_k_n_per_m, p.spring_r_m, p.pretension_m
        self._drives = (plant.actuator(KNEE), plant.actuator(HIP))
        # The emulator's own step, taken now: a real-time loop may wrap emulator.step in one
        # that calls this.
        self._emulator_step = emulator.step
        # The motors' work since the last record, over this long.
        self._rotor_j = self._elec_j = self._since_s = 0.0
        # Over the whole run, per drive (knee, hip): the sum of i^2 dt, and the steps whose
        # bridge applied the full bus (the voltage loop saturated: the rotor at its back-EMF
        # limit, not held by the current limiter): what the motor build's trade-off is judged on.
        self._i2_dt = [0.0, 0.0]
        self._full_bus = [0, 0]
        self._steps = 0

    def step(self) -> None:
        """One emulator step, adding the motors' work over it to what ``record`` reports.

        The plant applies the current it finds at the step's start, i_k, and moves the rotor
        by dt w_(k+1) (``sim.sea_plant.SeaPlant.step``): the rotor's power over step k is
        K_T i_k w_(k+1), not the product of one sample's current and speed. The electrical
        power is the step's voltage times the current's mean over the step. Every step counts,
        not only the recorded ones: the stiff rotor loop's current swings by amps within a
        millisecond (3.3 A r.m.s. per millisecond on the boom, against 5.7 A r.m.s.), so one
        step's power does not stand for the next one's.
        """
        plant = self.plant
        drives = self._drives
        i_knee, i_hip = drives[0].current_a, drives[1].current_a
        self._emulator_step()
        dt = plant.dt
        self._steps += 1
        for j, (board, drive, i_k) in enumerate(
            ((KNEE, drives[0], i_knee), (HIP, drives[1], i_hip))
        ):
            v = drive.voltage_v
            if v is None:
                continue  # the bridge opened at this step's start: no current over it
            w = plant.sense(board).w_r_rad_s
            sea = drive.params
            self._rotor_j += sea.k_t_nm_per_a * i_k * w * dt
            self._elec_j += v * motor_current_mean(i_k, v, w, dt, sea) * dt
            self._i2_dt[j] += i_k * i_k * dt
            # The duty set at the step's start: the bus has moved since (by R_supply x di).
            if abs(drive.duty) >= 0.999:
                self._full_bus[j] += 1
        self._since_s += dt

    def drive_summary(self) -> dict[str, dict[str, float]]:
        """Per joint over the run so far: r.m.s. current, mean copper loss, the winding's
        temperature now and the fraction of steps at the full bus."""
        span = self._steps * self.plant.dt or 1.0
        rms = {j: math.sqrt(self._i2_dt[k] / span) for k, j in enumerate(("knee", "hip"))}
        drives = dict(zip(("knee", "hip"), self._drives, strict=True))
        return {
            "current_rms_a": rms,
            "copper_loss_w": {j: d.params.r_ohm * rms[j] ** 2 for j, d in drives.items()},
            "winding_end_c": {j: d.temp_c for j, d in drives.items()},
            "full_bus_fraction": {
                j: self._full_bus[k] / (self._steps or 1) for k, j in enumerate(("knee", "hip"))
            },
        }

    def record(self) -> float:
        """One sample (its powers the means since the last sample); returns the hip axis height."""
        plant = self.plant
        span = self._since_s or 1.0
        p_rotor, p_elec = self._rotor_j / span, self._elec_j / span
        self._rotor_j = self._elec_j = self._since_s = 0.0
        knee_e, hip_e = plant.deflections()
        s_knee, s_hip = plant.sense(KNEE), plant.sense(HIP)
        pose = plant.body_pose()
        k, r, p = self._k, self._r, self._p
        com = plant.data.subtree_com[self._body]
        self.recorder.add(
            t=plant.time_s,
            grf_z=plant.foot_normal_force(),
            body_x=pose.x_m,
            com_z=float(com[2]),
            tau_hip=spring_torque(hip_e, k, r, p),
            tau_knee=spring_torque(knee_e, k, r, p),
            w_hip=s_hip.w_l_rad_s,
            w_knee=s_knee.w_l_rad_s,
            q_e_hip=hip_e,
            q_e_knee=knee_e,
            p_elec=p_elec,
            p_rotor=p_rotor,
            e_spring=spring_energy(knee_e, k, r, p) + spring_energy(hip_e, k, r, p),
            com_x=float(com[0]),
            foot_x=float(plant.data.site_xpos[self._foot][0]),
            pitch=pose.pitch_rad,
        )
        return pose.z_m


@dataclass(frozen=True, slots=True)
class Push:
    """An external push on the body: the environment's, applied through the plant (the
    controller only feels it through its sensors)."""

    at_s: float
    """Start of the push on the plant's clock."""
    impulse_ns: float
    """Horizontal impulse (world +x forward, negative backward)."""
    duration_s: float = 0.1
    """The impulse is spread evenly over this long."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.at_s) and self.at_s >= 0.0):
            raise HopRunError(f"push at_s must be a finite time >= 0 s, got {self.at_s!r}")
        if not (math.isfinite(self.impulse_ns) and abs(self.impulse_ns) <= 100.0):
            raise HopRunError(f"push impulse must lie in [-100, 100] N s, got {self.impulse_ns!r}")
        if not (math.isfinite(self.duration_s) and 0.001 <= self.duration_s <= 1.0):
            raise HopRunError(f"push duration must lie in [0.001, 1] s, got {self.duration_s!r}")

    def force_n(self, t_s: float) -> float:
        """The push's force at plant time t_s (zero outside the push)."""
        inside = self.at_s <= t_s < self.at_s + self.duration_s
        return self.impulse_ns / self.duration_s if inside else 0.0


class _Controller(Protocol):
    """What the loops drive: ``HopController`` or ``JumpController``."""

    def update(
        self, hip: JointSample, knee: JointSample, mocap: Iterable[MocapSample] = ()
    ) -> ControlOutput: ...


def _local_loop(
    emulator: Emulator,
    ctrl: _Controller,
    seconds: float,
    stream: MocapStream,
    recorder: HopRecorder,
    control_every: int,
    on_tick: Callable[[ControlOutput, JimiSeaPlant], None] | None,
    push: Push | None = None,
    motor: Motor = PANEL,
) -> tuple[bool, PlantTruth]:
    """Step boards, plant, motion capture and controller together: (whether it fell, the
    plant's truth that measured the run)."""
    if not 1 <= control_every <= 10:
        raise HopRunError(f"control_every must lie in [1, 10], got {control_every!r}")
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, hop_board_config(fw.loop.position, motor))
    host.drain()
    truth = PlantTruth(emulator, plant, recorder)
    clock = emulator.clock
    names = emulator.names
    frames: list[tuple[int, Telemetry] | None] = [None, None]
    pending: list[MocapSample] = []
    fresh_frames = 0
    body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "body"))
    for n in range(round(seconds / plant.dt)):
        if push is not None:
            plant.data.xfrc_applied[body, 0] = push.force_n(plant.time_s)
        truth.step()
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
        fresh_frames += fresh
        if fresh and knee_f is not None and hip_f is not None and fresh_frames >= control_every:
            fresh_frames = 0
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
                return True, truth
        if n % 2 == 1 and truth.record() < FALLEN_HIP_Z_M:
            return True, truth
        if any(fw.faults for fw in emulator.firmwares):
            return True, truth
    return False, truth


def run_local(
    scenario: str = "jimi",
    seconds: float = 10.0,
    command: HopCommand | None = None,
    *,
    gait: GaitParams | None = None,
    seed: int = 0,
    mocap: MocapSettings | None = None,
    params: TrueParams | None = None,
    control_every: int = 1,
    on_tick: Callable[[ControlOutput, JimiSeaPlant], None] | None = None,
    push: Push | None = None,
    motor: Motor = PANEL,
) -> dict[str, Any]:
    """Hop in-process on the emulator's simulated clock; returns the report (JSON-ready).

    ``control_every`` runs the controller on every n-th telemetry frame (1: at 1 kHz);
    ``on_tick(output, plant)`` is called after every controller tick (tests and plots);
    ``push`` pushes the body once (the environment, through the plant); ``motor`` is the
    boards' motor build: its winding in the plant, its firmware on the boards and its hop
    current limit. ``params`` gives the plant instead; with a motor other than the panel's
    they must hold that motor's winding (HopRunError otherwise).
    """
    check_run(scenario, seconds)
    if params is not None and motor is not PANEL and motor.truth(params.hyposea) != params.hyposea:
        # The boards run the motor's firmware: a plant with another winding would not be it.
        raise HopRunError(
            f"params give the plant a winding other than motor {motor.name!r}'s: leave params "
            f"out, or give them its winding (motor.truth)"
        )
    command = command or HopCommand()
    emulator = Emulator(scenario, params=params or hop_params(motor), constants=motor.firmware())
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise HopRunError(f"scenario {scenario!r} did not build the robot")
    ctrl = hop_controller(scenario, plant.params.hyposea, command, gait)
    stream = MocapStream(plant.body_pose, mocap or MocapSettings(seed=seed))
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=ctrl.dyn.total_mass_kg)
    fell, truth = _local_loop(
        emulator,
        ctrl,
        seconds,
        stream,
        recorder,
        control_every,
        on_tick,
        push,
        motor,
    )
    report = recorder.summary(fell=fell, spring_r_m=plant.params.hyposea.spring_r_m)
    report.update(_context(scenario, "local", command, ctrl, emulator, stream))
    report["motor"] = motor_report(motor, plant.params.hyposea) | truth.drive_summary()
    if push is not None:
        report["push"] = {
            "at_s": push.at_s,
            "impulse_ns": push.impulse_ns,
            "duration_s": push.duration_s,
        }
    return report


def _until_liftoff(t: np.ndarray, contact: np.ndarray, from_s: float) -> np.ndarray:
    """The samples from ``from_s`` until the first one after it without ``contact``."""
    since = t >= from_s
    off = np.flatnonzero(since & ~contact)
    return since & (t < (t[off[0]] if off.size else math.inf))


def run_jump(
    scenario: str = "jimi",
    *,
    params: JumpParams | None = None,
    seed: int = 0,
    on_tick: Callable[[ControlOutput, JimiSeaPlant], None] | None = None,
    motor: Motor = PANEL,
) -> dict[str, Any]:
    """``jimi jump``: one squat jump in-process; ``jump_height_m`` is the rise of the centre of
    mass from standing (before the crouch) to the apex, measured on the plant. ``motor`` as
    in ``run_local``."""
    if scenario not in SCENARIOS:
        raise HopRunError(f"--scenario must be one of {SCENARIOS}, got {scenario!r}")
    emulator = Emulator(scenario, params=hop_params(motor), constants=motor.firmware())
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise HopRunError(f"scenario {scenario!r} did not build the robot")
    mount = Mount.BOOM if scenario == "boom" else Mount.FREE
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(mount))
    ctrl = JumpController(dyn, plant.params.hyposea, params)
    stream = MocapStream(plant.body_pose, MocapSettings(seed=seed))
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=dyn.total_mass_kg)
    p = ctrl.params
    # Handed over to the hop controller, the run goes on hopping after the landing, long enough
    # to count hops.
    seconds = p.stand_s + p.squat_s + p.hold_s + 2.0 + (JUMP_HOP_S if ctrl.hands_over else 0.0)
    stages: dict[str, float] = {}

    def tick(out: ControlOutput, plant: JimiSeaPlant) -> None:
        stages.setdefault(ctrl.stage, plant.time_s)  # when each stage began, plant clock
        if on_tick is not None:
            on_tick(out, plant)

    fell, truth = _local_loop(emulator, ctrl, seconds, stream, recorder, 1, tick, None, motor)
    com_z = recorder.array("com_z")
    t = recorder.array("t")
    # The push on the plant: from the controller's push until the foot leaves the ground
    # (contact as in the hop report: a foot force above 2 N).
    grf = recorder.array("grf_z")
    push = _until_liftoff(t, grf > CONTACT_N, stages.get("push", math.inf))
    standing = float(com_z[(t > 0.1) & (t < p.stand_s)].mean())
    weight = dyn.total_mass_kg * 9.81
    pitch = recorder.array("pitch")
    max_pitch = float(np.abs(pitch).max())
    fell = fell or tumbled(pitch)
    # Handed over: the hops after the landing (None for the jump's own landing).
    hops = (
        after_landing(t, grf, pitch, stages.get("hop", math.inf), recorder.rate_hz)
        if ctrl.hop is not None
        else None
    )
    # The landing: from the controller's land stage (the foot near the ground) on; handed
    # over, the first touchdown's stance on the plant only (the hops after it are no part of
    # the jump's landing). None if the jump never got there (a zero would read as soft).
    if hops is not None:
        # Contact debounced as the hops after it are counted: a bounce does not end it.
        contact = debounced_contact(grf, recorder.rate_hz)
        landing = _until_liftoff(t, contact, hops["landing_s"])
    else:
        landing = t >= stages.get("land", math.inf)
    landing_w = (
        {j: float(abs(recorder.array(f"w_{j}")[landing]).max()) for j in ("hip", "knee")}
        if landing.any()
        else None
    )
    # The jump's apex is before its landing (the hops after it are not the jump).
    flying = t < hops["landing_s"] if hops is not None else np.ones_like(t, dtype=bool)
    apex = float(com_z[flying].max())
    return {
        "jump_height_m": apex - standing,
        "standing_com_z_m": standing,
        "apex_com_z_m": apex,
        "peak_grf_bw": float(grf.max()) / weight,
        # Over the whole run: peak_torque_nm, peak_speed_rad_s, peak_spring_stroke_m, margins.
        **recorder.limit_peaks(np.ones_like(t, dtype=bool), plant.params.hyposea.spring_r_m),
        "landing_peak_speed_rad_s": landing_w,
        "push_peak_speed_rad_s": {
            j: float(abs(recorder.array(f"w_{j}")[push]).max(initial=0.0)) for j in ("hip", "knee")
        },
        "speed_limit_rad_s": p.speed_limit_rad_s or None,
        "max_pitch_rad": max_pitch,
        "ended_in": _jump_ending(hops, fell),
        "after_landing": hops,
        # When each of the controller's stages began (plant clock), and the jump's apex.
        "stages": stages | {"apex": float(t[flying][np.argmax(com_z[flying])])},
        "bound": ctrl.bound.as_dict(),
        "fell": fell,
        "scenario": scenario,
        "faults": {fw.name: fw.faults for fw in emulator.firmwares},
        "motor": motor_report(motor, plant.params.hyposea) | truth.drive_summary(),
    }


def _jump_ending(hops: dict[str, Any] | None, fell: bool) -> str:
    """How the jump ended: a fall, hopping (hops counted on the plant after the landing) or
    standing (the jump's own landing, or no hop after it)."""
    if fell:
        return "fall"
    return "hopping" if hops is not None and hops["hops"] > 0 else "standing"


def motor_report(motor: Motor, sea: HypoSeaParams) -> dict[str, Any]:
    """The motor build a run used, as the plant has it: winding, limit and what they give."""
    return {
        "name": motor.name,
        "k_t_nm_per_a": sea.k_t_nm_per_a,
        "r_ohm": sea.r_ohm,
        "l_h": sea.l_h,
        "current_limit_a": motor.hop_current_limit_ma * 1e-3,
        "pos_p_gain": motor.hop_pos_p_gain,
        "limit_torque_nm": motor.hop_torque_nm(sea.gear_ratio),
        "no_load_joint_speed_rad_s": rotor_joint_speed_rad_s(sea),
    }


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
            "dropped_future": est.from_future,
            "latency_ms": {
                "p50": 1e3 * lat[len(lat) // 2] if lat else 0.0,
                "max": 1e3 * lat[-1] if lat else 0.0,
            },
        },
    }


# ------------------------------------------------------------------------------------- CLI
def _print_hop(report: dict[str, Any]) -> None:
    print(
        f"{report['scenario']} over {report['transport']}, {report['seconds']:.1f} s: "
        f"{'FELL' if report['fell'] else 'no fall'}, {report['hop_hz']:.3f} hops/s, "
        f"stance {100 * report['stance_fraction']:.1f} %"
    )
    print(
        f"  peak GRF {report['peak_grf_bw']:.2f} BW (formula {report['formula_peak_grf_bw']:.2f}),"
        f" speed {report['mean_speed_mps']:.3f} m/s, apex {report['apex_height_m']['mean']:.3f}"
        f" +- {report['apex_height_m']['std']:.4f} m"
    )
    print(f"  peak torque {report['peak_torque_nm']} Nm, speed {report['peak_speed_rad_s']} rad/s")
    print(f"  margins {report['margins']}")


def cmd_hop(args: Any) -> int:
    """``jimi hop``: hop (or run with --speed) and report."""
    try:
        command = HopCommand(speed_mps=args.speed, hop_height_m=args.height)
    except JimiError as err:
        raise HopRunError(str(err)) from err
    if args.transport not in TRANSPORTS:
        raise HopRunError(f"--transport must be one of {TRANSPORTS}, got {args.transport!r}")
    every = {1000: 1, 500: 2}.get(args.control_hz)
    if every is None:
        raise HopRunError(f"--control-hz must be 1000 or 500, got {args.control_hz!r}")
    push = _push(args)
    motor = _motor(args.motor)
    if args.transport == "udp":
        if motor is not PANEL:
            raise HopRunError(f"--motor {motor.name} needs --transport local")
        from console.hop_udp import run_udp  # the child process only when asked for

        report = run_udp(args.scenario, args.seconds, command, seed=args.seed, control_every=every)
    else:
        report = run_local(
            args.scenario,
            args.seconds,
            command,
            seed=args.seed,
            control_every=every,
            push=push,
            motor=motor,
        )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_hop(report)
    return 0


def cmd_jump(args: Any) -> int:
    """``jimi jump``: one squat jump and its height."""
    if args.transport != "local":
        raise HopRunError(
            f"jimi jump runs in-process only: --transport local, got {args.transport!r}"
        )
    params = JumpParams(speed_limit_rad_s=0.0) if args.no_speed_limit else None
    report = run_jump(args.scenario, params=params, seed=args.seed, motor=_motor(args.motor))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        bound, margins = report["bound"], report["margins"]
        landing = report["landing_peak_speed_rad_s"]
        landed = f"landing knee {landing['knee']:.2f} rad/s" if landing else "no landing"
        print(
            f"{report['scenario']}: jumped {report['jump_height_m']:.3f} m "
            f"(ended in {report['ended_in']}); the model's bound "
            f"{bound['height_m']:.3f} m within {bound['speed_limit_rad_s']:g} rad/s, "
            f"push knee {report['push_peak_speed_rad_s']['knee']:.2f} rad/s, "
            f"{landed}; margins "
            f"{margins['torque_nm']:.1f} Nm, {margins['speed_rad_s']:.2f} rad/s"
        )
    return 0


def _push(args: argparse.Namespace) -> Push | None:
    """The push ``--push``, ``--push-at`` and ``--push-s`` ask for (None without ``--push``);
    a push that would not fit in the run is refused, as are its timing options without it."""
    if args.push == 0.0:
        if args.push_at != _PUSH_AT_S or args.push_s != _PUSH_S:
            raise HopRunError("--push-at and --push-s need --push N_S (the push's impulse)")
        return None
    if args.transport == "udp":
        raise HopRunError("--push needs --transport local (the push acts on the plant)")
    push = Push(args.push_at, args.push, args.push_s)
    if push.at_s + push.duration_s > args.seconds:
        raise HopRunError(
            f"the push ends at {push.at_s + push.duration_s:g} s, after the run's "
            f"--seconds {args.seconds:g}: push earlier or run longer"
        )
    return push


def _motor(name: str) -> Motor:
    try:
        return motors.motor(name)
    except SimError as err:
        raise HopRunError(f"--motor must be one of {sorted(MOTORS)}, got {name!r}") from err


_MOTOR_HELP = "the boards' motor build: panel (default, K_T 0.3) or table (K_T 0.14, 10.6 rad/s)"


def register(subparsers: Any) -> None:
    """Add ``jimi hop`` and ``jimi jump`` to the CLI."""
    hop = subparsers.add_parser("hop", help="hop or run with the balance controller")
    hop.add_argument("--scenario", default="jimi", choices=SCENARIOS, help="default jimi (free)")
    hop.add_argument("--seconds", type=float, default=10.0)
    hop.add_argument("--speed", type=float, default=0.0, help="forward speed command [m/s]")
    hop.add_argument(
        "--height", type=float, default=HopCommand().hop_height_m, help="hop height [m]"
    )
    hop.add_argument(
        "--transport", default="udp", help="udp (emulator process, real time) or local (fast)"
    )
    hop.add_argument("--control-hz", type=int, default=1000, help="controller rate: 1000 or 500")
    hop.add_argument("--seed", type=int, default=0, help="motion-capture latency and noise seed")
    hop.add_argument("--push", type=float, default=0.0, help="push the body by this [N s]")
    hop.add_argument("--push-at", type=float, default=_PUSH_AT_S, help="when to push [s]")
    hop.add_argument(
        "--push-s", type=float, default=_PUSH_S, help="how long the push lasts [s] (0.001-1)"
    )
    hop.add_argument("--motor", default=PANEL.name, help=_MOTOR_HELP)
    hop.add_argument("--json", action="store_true", help="print the report as JSON")
    hop.set_defaults(run=cmd_hop)
    jump = subparsers.add_parser("jump", help="one squat jump, as high as the actuators allow")
    jump.add_argument("--scenario", default="jimi", choices=SCENARIOS, help="default jimi (free)")
    jump.add_argument("--seed", type=int, default=0)
    jump.add_argument("--transport", default="local", help="local only: the jump runs in-process")
    jump.add_argument("--motor", default=PANEL.name, help=_MOTOR_HELP)
    jump.add_argument(
        "--no-speed-limit",
        action="store_true",
        help="push until the leg is straight, beyond the joints' 10.6 rad/s",
    )
    jump.add_argument("--json", action="store_true", help="print the report as JSON")
    jump.set_defaults(run=cmd_jump)
