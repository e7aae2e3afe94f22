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

import asyncio
import math
import multiprocessing
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any, Final, Protocol

import mujoco

from backend.balance.controller import ControlOutput, HopController
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.jump import JumpController, JumpParams
from backend.balance.metrics import HopRecorder
from backend.balance.state import JointSample, MocapSample, Phase
from backend.hyposea import HypoSeaParams, spring_energy, spring_torque
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from console.errors import ConsoleError
from drivers.client import BoardClient, BoardNetwork, TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, BoardConfig, Command, InputMode, Telemetry
from drivers.protocol import decode
from sim.emulator import Emulator, LocalHost
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapError, MocapSender, MocapSettings, MocapStream, decode_mocap
from sim.params import TrueParams
from sim.server import EmulatorServer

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
    12 A (61 Nm at the joint). The 500 ms watchdog stops the robot if the host goes quiet
    (a loaded machine can starve the host for a hundred milliseconds; the client heartbeats
    every 100 ms besides).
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
        watchdog_ms=500,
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


def _controller(
    scenario: str, sea: HypoSeaParams, command: HopCommand, gait: GaitParams | None
) -> HopController:
    mount = Mount.BOOM if scenario == "boom" else Mount.FREE
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(mount))
    # The controller's belief of the springs is the plant's truth here (no identification).
    return HopController(dyn, sea=sea, command=command, gait=gait)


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
) -> bool:
    """Step boards, plant, motion capture and controller together; True if it fell."""
    if not 1 <= control_every <= 10:
        raise HopRunError(f"control_every must lie in [1, 10], got {control_every!r}")
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, hop_board_config(fw.loop.position))
    host.drain()
    truth = _Truth(emulator, plant, recorder)
    clock = emulator.clock
    names = emulator.names
    frames: list[tuple[int, Telemetry] | None] = [None, None]
    pending: list[MocapSample] = []
    fresh_frames = 0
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
                return True
        if n % 2 == 1 and truth.record() < FALLEN_HIP_Z_M:
            return True
        if any(fw.faults for fw in emulator.firmwares):
            return True
    return False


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
) -> dict[str, Any]:
    """Hop in-process on the emulator's simulated clock; returns the report (JSON-ready).

    ``control_every`` runs the controller on every n-th telemetry frame (1: at 1 kHz);
    ``on_tick(output, plant)`` is called after every controller tick (tests and plots).
    """
    _check(scenario, seconds)
    command = command or HopCommand()
    emulator = Emulator(scenario, params=params or hop_params())
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise HopRunError(f"scenario {scenario!r} did not build the robot")
    ctrl = _controller(scenario, plant.params.hyposea, command, gait)
    stream = MocapStream(plant.body_pose, mocap or MocapSettings(seed=seed))
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=ctrl.dyn.total_mass_kg)
    fell = _local_loop(emulator, ctrl, seconds, stream, recorder, control_every, on_tick)
    report = recorder.summary(fell=fell, spring_r_m=plant.params.hyposea.spring_r_m)
    report.update(_context(scenario, "local", command, ctrl, emulator, stream))
    return report


def run_jump(
    scenario: str = "jimi",
    *,
    params: JumpParams | None = None,
    seed: int = 0,
    on_tick: Callable[[ControlOutput, JimiSeaPlant], None] | None = None,
) -> dict[str, Any]:
    """``jimi jump``: one squat jump in-process; ``jump_height_m`` is the rise of the centre of
    mass from standing (before the crouch) to the apex, measured on the plant."""
    if scenario not in SCENARIOS:
        raise HopRunError(f"--scenario must be one of {SCENARIOS}, got {scenario!r}")
    emulator = Emulator(scenario, params=hop_params())
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise HopRunError(f"scenario {scenario!r} did not build the robot")
    mount = Mount.BOOM if scenario == "boom" else Mount.FREE
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(mount))
    ctrl = JumpController(dyn, plant.params.hyposea, params)
    stream = MocapStream(plant.body_pose, MocapSettings(seed=seed))
    recorder = HopRecorder(rate_hz=1.0 / (2 * plant.dt), mass_kg=dyn.total_mass_kg)
    p = ctrl.params
    seconds = p.stand_s + p.squat_s + p.hold_s + 2.0
    fell = _local_loop(emulator, ctrl, seconds, stream, recorder, 1, on_tick)
    com_z = recorder.array("com_z")
    t = recorder.array("t")
    standing = float(com_z[(t > 0.1) & (t < p.stand_s)].mean())
    grf = recorder.array("grf_z")
    weight = dyn.total_mass_kg * 9.81
    return {
        "jump_height_m": float(com_z.max()) - standing,
        "standing_com_z_m": standing,
        "apex_com_z_m": float(com_z.max()),
        "peak_grf_bw": float(grf.max()) / weight,
        "peak_torque_nm": {
            j: float(abs(recorder.array(f"tau_{j}")).max()) for j in ("hip", "knee")
        },
        "peak_speed_rad_s": {
            j: float(abs(recorder.array(f"w_{j}")).max()) for j in ("hip", "knee")
        },
        "fell": fell,
        "scenario": scenario,
        "faults": {fw.name: fw.faults for fw in emulator.firmwares},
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
            "latency_ms": {
                "p50": 1e3 * lat[len(lat) // 2] if lat else 0.0,
                "max": 1e3 * lat[-1] if lat else 0.0,
            },
        },
    }


# ------------------------------------------------------------------------------------- UDP
#: Time allowed for the emulator process to come up (imports MuJoCo and builds the plant).
_START_TIMEOUT_S: Final = 60.0


def _plant_process(scenario: str, mocap_port: int, seed: int, conn: Connection) -> None:
    """Child process: the emulator over UDP in real time, the motion capture pumped from its
    loop, and the plant's truth recorded at 1 kHz for the report until told to stop."""
    server = EmulatorServer(scenario, host="127.0.0.1", port=0, params=hop_params(), flash_dir=None)
    emulator = server.emulator
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    recorder = HopRecorder(
        rate_hz=1.0 / (2 * plant.dt), mass_kg=float(plant.model.body_subtreemass[1])
    )
    truth = _Truth(emulator, plant, recorder)
    sender = MocapSender(plant.body_pose, ("127.0.0.1", mocap_port), MocapSettings(seed=seed))
    step = emulator.step
    steps = 0
    recording = False
    hip_low = False

    def step_and_watch() -> None:
        # Runs in the server's loop thread, after every physics step.
        nonlocal steps, hip_low
        step()
        steps += 1
        sender.pump(time.monotonic_ns())
        if recording and steps % 2 == 0 and truth.record() < FALLEN_HIP_Z_M:
            hip_low = True

    emulator.step = step_and_watch  # type: ignore[method-assign]
    with server:
        conn.send(server.endpoints)
        while True:
            message = conn.recv()
            if message == "record":
                recording = True
            elif message == "fallen?":
                conn.send(hip_low)
            else:
                break
    sender.close()
    stats = server.stats()
    conn.send(
        {
            "columns": recorder.columns,
            "faults": {fw.name: fw.faults for fw in emulator.firmwares},
            "latencies_s": sender.stream.latencies_s,
            "loop": {
                "overruns": stats.overruns,
                "late_max_us": stats.late_max_us,
                "step_mean_us": stats.step_mean_us,
            },
        }
    )
    conn.close()


class _UdpHop:
    """The host side over UDP: a BoardClient per board, the mocap socket, the controller."""

    def __init__(self, ctrl: HopController, clients: list[BoardClient], control_every: int) -> None:
        self.ctrl = ctrl
        self.clients = clients
        self.control_every = control_every
        self.pending: list[MocapSample] = []
        self.latest: list[TelemetryFrame | None] = [None, None]
        self.fresh = 0
        self.ticks = 0
        self.fallen = False
        self.malformed_mocap = 0

    def on_frame(self, frame: TelemetryFrame) -> None:
        """A board's frame arrived: tick once both boards have spoken since the last tick."""
        index = KNEE if frame.board == "Knee" else HIP
        self.latest[index] = frame
        self.fresh += 1
        knee, hip = self.latest
        if knee is None or hip is None or self.fresh < 2 * self.control_every:
            return
        self.fresh = 0
        out = self.ctrl.update(
            joint_sample(hip.telemetry, hip.board_time_us),
            joint_sample(knee.telemetry, knee.board_time_us),
            self.pending,
        )
        self.pending = []
        self.ticks += 1
        hip_counts, knee_counts = out.rotor_counts_hip_knee
        self.clients[KNEE].command(InputMode.POSITION, position=knee_counts)
        self.clients[HIP].command(InputMode.POSITION, position=hip_counts)
        if out.phase is Phase.FALLEN:
            self.fallen = True

    def on_mocap(self, sock: socket.socket) -> None:
        """Read every waiting motion-capture datagram."""
        while True:
            try:
                data = sock.recv(256)
            except BlockingIOError:
                return
            except OSError:
                self.malformed_mocap += 1
                return
            try:
                self.pending.append(decode_mocap(data)[1])
            except MocapError:
                self.malformed_mocap += 1


async def _host(
    endpoints: list[tuple[str, str, int]],
    mocap_sock: socket.socket,
    conn: Connection,
    ctrl: HopController,
    seconds: float,
    control_every: int,
) -> tuple[bool, int]:
    network = await BoardNetwork.open("127.0.0.1")
    loop = asyncio.get_running_loop()
    try:
        clients = [network.board(host, port, name=name) for name, host, port in endpoints]
        for client in clients:
            client.start()
        for client in clients:
            frame = await client.next_frame(timeout_s=5.0)
            await client.write_config(hop_board_config(frame.telemetry.position))
            await client.move()
        hop = _UdpHop(ctrl, clients, control_every)
        loop.add_reader(mocap_sock.fileno(), hop.on_mocap, mocap_sock)
        for client in clients:
            client.subscribe(hop.on_frame)
        conn.send("record")
        end = loop.time() + seconds
        fell = False
        while loop.time() < end and not fell:
            await asyncio.sleep(0.25)
            conn.send("fallen?")
            fell = hop.fallen or bool(conn.recv())
        loop.remove_reader(mocap_sock.fileno())
        for client in clients:
            await client.stop()
        return fell, hop.ticks
    finally:
        await network.close()


def run_udp(
    scenario: str = "jimi",
    seconds: float = 10.0,
    command: HopCommand | None = None,
    *,
    gait: GaitParams | None = None,
    seed: int = 0,
    control_every: int = 1,
) -> dict[str, Any]:
    """Hop over loopback UDP against the emulator in real time (a child process)."""
    _check(scenario, seconds)
    command = command or HopCommand()
    mocap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mocap_sock.bind(("127.0.0.1", 0))
    mocap_sock.setblocking(False)
    parent, child = multiprocessing.get_context("spawn").Pipe()
    process = multiprocessing.get_context("spawn").Process(
        target=_plant_process,
        args=(scenario, mocap_sock.getsockname()[1], seed, child),
        name="hop-emulator",
        daemon=True,
    )
    process.start()
    try:
        if not parent.poll(_START_TIMEOUT_S):
            raise HopRunError("the emulator process did not start")
        endpoints = parent.recv()
        ctrl = _controller(scenario, hop_params().hyposea, command, gait)
        wall = time.perf_counter()
        cpu = time.process_time()
        fell, ticks = asyncio.run(
            _host(endpoints, mocap_sock, parent, ctrl, seconds, control_every)
        )
        wall = time.perf_counter() - wall
        cpu = time.process_time() - cpu
        parent.send("stop")
        result = parent.recv() if parent.poll(30.0) else None
    finally:
        process.join(timeout=30.0)
        if process.is_alive():
            process.kill()
        mocap_sock.close()
    if result is None:
        raise HopRunError("the emulator process sent no record")
    recorder = HopRecorder(rate_hz=1000.0, mass_kg=ctrl.dyn.total_mass_kg)
    recorder.columns = result["columns"]
    faults = result["faults"]
    report = recorder.summary(
        fell=fell or any(faults.values()), spring_r_m=hop_params().hyposea.spring_r_m
    )
    est = ctrl.estimator.counters()
    lat = sorted(result["latencies_s"])
    report.update(
        {
            "scenario": scenario,
            "transport": "udp",
            "seconds": seconds,
            "command": {"speed_mps": command.speed_mps, "hop_height_m": command.hop_height_m},
            "formula_peak_grf_bw_planned": ctrl.formula_peak_n / (ctrl.dyn.total_mass_kg * 9.81),
            "faults": faults,
            "control_hz": ticks / wall if wall > 0 else 0.0,
            "host_cpu_fraction": cpu / wall if wall > 0 else 0.0,
            "emulator_loop": result["loop"],
            "mocap": {
                "fused": est.fused,
                "dropped_old": est.too_old,
                "latency_ms": {
                    "p50": 1e3 * lat[len(lat) // 2] if lat else 0.0,
                    "max": 1e3 * lat[-1] if lat else 0.0,
                },
            },
        }
    )
    return report
