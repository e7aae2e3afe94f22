"""The runs behind ``jimi control``: one controller on one task of the stand, against the
emulator.

Over UDP (the default) the emulator, in a process of its own, serves the Knee and Hip
boards on loopback and the controller talks to them through ``drivers.client.BoardClient``,
as the console does: every Knee frame (1 kHz) the latest frame of each board goes through
``backend.control.stand``, whose torque loop sends each board a rotor position setpoint.
``--headless`` runs the same loop on the in-process emulator, every datagram encoded and
decoded, on simulated time.

The force plate and the push of the ``push`` task are the stand's instruments: read from and
applied to the emulator's plant (``StandInstruments``; over UDP through the emulator process,
``console.stand_process``), never seen by the controller (it estimates the contact force from
the springs).
"""

from __future__ import annotations

import asyncio
import bisect
import time
from dataclasses import replace
from typing import Any, Final, Protocol

import mujoco
import numpy as np

from backend.control.controllers import ControllerOptions
from backend.control.names import TaskName
from backend.control.stand import HIP_BOARD, KNEE_BOARD, StandLoop, StandTick
from console.control_run import STIFFNESS_LAWS, ControlRunError, check_request
from drivers.client import BoardClient, BoardNetwork, stop_boards
from drivers.messages import BoardConfig, Heartbeat, InputMode, Telemetry
from drivers.protocol import decode
from sim.emulator import Emulator, LocalHost
from sim.jimi_sea_plant import JimiSeaPlant
from sim.params import TrueParams

#: The rotor window of the leg (the knee's range is 17 x 2.6 rad of rotor).
POSITION_WINDOW: Final = 50_000_000
#: The boards' config for the run: POSITION mode at 1 kHz telemetry; a watchdog loose enough
#: for a loaded machine (the client heartbeats at a tenth of it while holding).
RUN_CONFIG: Final = BoardConfig(
    input_mode=InputMode.POSITION,
    bcast_period=2,
    min_position=-POSITION_WINDOW,
    max_position=POSITION_WINDOW,
    watchdog_ms=500,
    pos_p_gain=400_000,
)
PHYSICS_HZ: Final = 2000.0
#: Over UDP the stand runs in a process of its own at the boards' 2 kHz. At 1 kHz, with the
#: sampled current acting over each step (one step of actuation delay), the boards' position
#: loop at RUN_CONFIG's gain drove the Hip into Overcurrent within 0.1 s.
UDP_PHYSICS_HZ: Final = 2000.0
#: A UDP run gives up after this many times the task's length (its board time is simulated
#: time, which falls behind the wall clock when the emulator cannot keep real time).
UDP_SLACK_S: Final = 10.0


class Instruments(Protocol):
    """The stand's force plate and pusher, wherever the plant runs."""

    def normal_force_n(self) -> float:
        """The plate's normal force on the foot [N]."""
        ...

    def push(self, force_xz_n: np.ndarray) -> None:
        """Apply a world (x, z) force to the foot [N]."""
        ...


class StandInstruments:
    """The stand's force plate and a pusher on the foot, on the emulator's plant.

    Both touch only the plant's sensor data and applied forces (a few floats), so the UDP run
    may use them beside the emulator's thread.
    """

    def __init__(self, plant: JimiSeaPlant) -> None:
        self.plant = plant
        model = plant.model
        geom = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "foot"))
        self._site = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "foot"))
        self._body = int(model.geom_bodyid[geom])

    def normal_force_n(self) -> float:
        """The plate's normal force on the foot [N]."""
        return self.plant.foot_normal_force()

    def push(self, force_xz_n: np.ndarray) -> None:
        """Apply a world (x, z) force at the foot centre (its moment about the shank's CoM)."""
        data = self.plant.data
        force = np.array([force_xz_n[0], 0.0, force_xz_n[1]])
        arm = data.site_xpos[self._site] - data.xipos[self._body]
        data.xfrc_applied[self._body, :3] = force
        data.xfrc_applied[self._body, 3:] = np.cross(arm, force)


def stand_plant(emulator: Emulator) -> JimiSeaPlant:
    """The emulator's robot plant (ControlRunError for a scenario without the leg)."""
    plant = emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise ControlRunError(f"scenario {emulator.scenario!r} has no leg to control")
    return plant


def _board_index(emulator: Emulator) -> tuple[int, int]:
    names = list(emulator.names)
    return names.index(HIP_BOARD), names.index(KNEE_BOARD)


class _Run:
    """Bookkeeping shared by both transports: score, instruments, torque statistics."""

    def __init__(self, loop: StandLoop, instruments: Instruments) -> None:
        self.loop, self.instruments = loop, instruments
        self.pushing = loop.task.name is TaskName.PUSH
        self.ticks = 0
        self.peak_torque = np.zeros(2)
        self.longest_tick_s = 0.0
        """The longest board time between two ticks."""
        self.skipped_frames = 0
        """Knee frames that arrived while a tick computed (UDP runs: latest wins)."""
        self.command_lags: list[int] = []
        """Per tick, the Knee commands sent but not yet applied (UDP runs)."""
        self.disarmed = False
        """A board disarmed before the run's end (UDP runs): the report is of a partial run."""

    def tick(self, hip: Telemetry, knee: Telemetry, board_time_us: int) -> StandTick:
        out = self.loop.step(hip, knee, board_time_us)
        if self.pushing:
            self.instruments.push(out.reference.push_n)
        self.loop.score.add(out.reading, self.instruments.normal_force_n())
        self.ticks += 1
        self.peak_torque = np.maximum(self.peak_torque, np.abs(out.torque_nm))
        if self.ticks > 1:
            self.longest_tick_s = max(self.longest_tick_s, out.reading.dt_s)
        return out

    def report(
        self, transport: str, faults: dict[str, int], wall_s: float, keep_series: bool = False
    ) -> dict[str, Any]:
        loop = self.loop
        stiffness = loop.options.stiffness_n_per_m if loop.name in STIFFNESS_LAWS else None
        out = {
            "scenario": "stand",
            "controller": loop.name,
            "task": loop.task.name.value,
            "transport": transport,
            "seconds": loop.duration_s,
            "ticks": self.ticks,
            "wall_s": wall_s,
            **loop.score.report(stiffness),
            "peak_torque_nm": {
                "hip": float(self.peak_torque[0]),
                "knee": float(self.peak_torque[1]),
            },
            "saturated_torque_requests": loop.torque_loop.saturations,
            "skipped_frames": self.skipped_frames,
            "faults": faults,
            "completed": not self.disarmed,
        }
        if self.command_lags:
            lags = np.array(self.command_lags)
            out["command_lag_ticks"] = {
                "p50": float(np.percentile(lags, 50)),
                "p99": float(np.percentile(lags, 99)),
                "max": int(lags.max()),
            }
            # Board time per tick, and how long a command took to act at the 99th percentile
            # (its own tick plus the ticks it waited): the loop's delay as the leg saw it.
            tick_ms = 1000.0 * loop.sensing_time_s / max(self.ticks - 1, 1)
            out["tick_interval_ms"] = tick_ms
            out["tick_interval_ms_max"] = 1000.0 * self.longest_tick_s
            out["command_delay_ms_p99"] = (out["command_lag_ticks"]["p99"] + 1.0) * tick_ms
        if keep_series:
            t, e = loop.score.joint_error_series()
            out["joint_error_series"] = (t.tolist(), e.tolist())
        return out


def run_headless(
    controller: str,
    task: str,
    options: ControllerOptions | None = None,
    *,
    scenario: str = "stand",
    emulator: Emulator | None = None,
    keep_series: bool = False,
) -> dict[str, Any]:
    """The run on the in-process emulator (simulated time, every datagram encoded and decoded).

    ``emulator`` lets a caller change the plant first (e.g. the plate's friction);
    ``keep_series`` adds ``joint_error_series`` (times and errors of the joint tasks).
    """
    check_request(scenario, controller, task)
    emu = Emulator(scenario, physics_hz=PHYSICS_HZ) if emulator is None else emulator
    plant = stand_plant(emu)
    hip_i, knee_i = _board_index(emu)
    host = LocalHost(emu)
    for k, fw in enumerate(emu.firmwares):
        host.arm(k, replace(RUN_CONFIG, desired_position=fw.loop.position))
    host.drain()
    started = time.perf_counter()
    steps_per_tick = round(RUN_CONFIG.bcast_period * 0.5e-3 / plant.dt)
    frames: dict[int, tuple[Telemetry, int]] = {}
    run: _Run | None = None
    while run is None or run.loop.sensing_time_s < run.loop.duration_s:
        for _ in range(steps_per_tick):
            emu.step()
        for k, name in enumerate(emu.names):
            for data, _ in emu.outbox(name):
                packet = decode(data, from_board=True)
                if isinstance(packet.message, Telemetry):
                    frames[k] = (packet.message, packet.timestamp_us)
        if len(frames) < len(emu.names):
            continue
        (hip, _), (knee, stamp) = frames[hip_i], frames[knee_i]
        if run is None:
            run = _Run(StandLoop(controller, task, emu.params.hyposea, hip, knee, options),
                       StandInstruments(plant))  # fmt: skip
        out = run.tick(hip, knee, stamp)
        host.send(hip_i, out.hip)
        host.send(knee_i, out.knee)
        if run.ticks % 100 == 0:
            for k in range(len(emu.names)):
                host.send(k, Heartbeat(hold=True))
    faults = {fw.name: fw.faults for fw in emu.firmwares}
    return run.report("headless", faults, time.perf_counter() - started, keep_series)


#: How long the held leg settles before the run is planned from its pose [s].
HOLD_SETTLE_S = 0.3


async def _arm(client: BoardClient, telemetry: Telemetry) -> None:
    """Config for the run, then MOVE, holding the rotor where it is."""
    await client.write_config(replace(RUN_CONFIG, desired_position=telemetry.position))
    await client.move()


async def run_udp_async(
    controller: str,
    task: str,
    options: ControllerOptions | None = None,
    *,
    scenario: str = "stand",
    keep_series: bool = False,
) -> dict[str, Any]:
    """The run over UDP on loopback against the stand's emulator in a process of its own."""
    from console.stand_process import StandProcess

    check_request(scenario, controller, task)
    params = TrueParams().hyposea  # the emulator's defaults: the controller's belief too
    stand = StandProcess(scenario, UDP_PHYSICS_HZ)
    with stand:
        ports = {name: port for name, _, port in stand.endpoints}
        network = await BoardNetwork.open("127.0.0.1")
        try:
            hip = network.board("127.0.0.1", ports[HIP_BOARD], name=HIP_BOARD)
            knee = network.board("127.0.0.1", ports[KNEE_BOARD], name=KNEE_BOARD)
            hip.start()
            knee.start()
            first = [(await c.next_frame(timeout_s=2.0)).telemetry for c in (hip, knee)]
            # Held at once where the leg is: with the bridges open the preloaded leg creeps on
            # the plate, and a plan from a pose it has left starts the run off its path.
            for client, telemetry in zip((hip, knee), first, strict=True):
                await _arm(client, telemetry)
            await asyncio.sleep(HOLD_SETTLE_S)
            first = [(await c.next_frame(timeout_s=2.0)).telemetry for c in (hip, knee)]
            # Planned off the event loop, which keeps reading the boards and feeding their
            # watchdogs meanwhile (no backlog of stale frames afterwards).
            loop = await asyncio.to_thread(
                StandLoop, controller, task, params, first[0], first[1], options
            )
            started = time.perf_counter()
            try:
                result = await _udp_loop(loop, stand, hip, knee)
            except TimeoutError:
                raise ControlRunError(
                    f"the run did not finish within {UDP_SLACK_S} times its length: telemetry "
                    f"came too slowly or the boards disarmed (Knee frames "
                    f"{knee.counters().frames}; {_board_states(hip, knee)})"
                ) from None
            faults = {c.name: c.latest.telemetry.faults if c.latest else -1 for c in (hip, knee)}
            wall = time.perf_counter() - started
            # The emulator ends with the block anyway: a lost STOP is not an error of the run.
            await stop_boards((hip, knee))
        finally:
            await network.close()
    report = result.report("udp", faults, wall, keep_series)
    report["emulator"] = stand.stats
    return report


def _board_states(*clients: BoardClient) -> str:
    """Each board's armed flag and faults from its latest frame, for error messages."""
    states = []
    for client in clients:
        frame = client.latest
        if frame is None:
            states.append(f"{client.name}: no telemetry")
        else:
            t = frame.telemetry
            names = [f.name for f in t.fault_set if f.name] or ["none"]
            states.append(f"{client.name}: armed {t.armed}, faults {', '.join(names)}")
    return "; ".join(states)


async def _udp_loop(
    loop: StandLoop, instruments: Instruments, hip: BoardClient, knee: BoardClient
) -> _Run:
    run: _Run | None = None
    budget = None
    # Knee commands sent (sequence numbers, increasing) and, per tick, how many of them the
    # board had not yet applied: the loop's latency in ticks.
    sent: list[int] = []
    lags: list[int] = []
    # Latest wins: a tick runs on the newest Knee frame; frames that arrived while the last
    # tick computed are skipped (counted), never queued behind it as stale state.
    fresh = asyncio.Event()
    unsubscribe = knee.subscribe(lambda _frame: fresh.set())
    last_seq = None
    seq0: int | None = None
    try:
        async with asyncio.timeout(UDP_SLACK_S) as deadline:
            while True:
                await fresh.wait()
                fresh.clear()
                frame, latest_hip = knee.latest, hip.latest
                if frame is None or latest_hip is None:
                    continue
                armed = frame.telemetry.armed and latest_hip.telemetry.armed
                if not armed:
                    if run is None:
                        continue
                    # A board disarmed mid-run (a fault, its watchdog): the run ends now and
                    # reports what it measured, instead of waiting out its time budget.
                    run.disarmed = True
                    break
                if run is None:
                    run = _Run(loop, instruments)
                    # A loaded machine runs the emulator slower than real time: allow for it.
                    budget = asyncio.get_running_loop().time() + UDP_SLACK_S * loop.duration_s
                    deadline.reschedule(budget)
                elif last_seq is not None:
                    run.skipped_frames += max(0, ((frame.seq - last_seq) & 0xFFFFFFFF) - 1)
                last_seq = frame.seq
                applied = frame.telemetry.last_cmd_seq
                lags.append(len(sent) - bisect.bisect_right(sent, applied))
                if seq0 is None:
                    seq0 = frame.seq
                # Time by the board's frames (one every broadcast period of its own control
                # ticks), not its clock: an emulator that cannot keep real time on a busy
                # machine still stamps the wall clock, while its physics runs slower.
                board_us = ((frame.seq - seq0) & 0xFFFFFFFF) * RUN_CONFIG.bcast_period * 500
                out = run.tick(latest_hip.telemetry, frame.telemetry, board_us)
                hip.command(InputMode(out.hip.mode), position=out.hip.position)
                sent.append(knee.command(InputMode(out.knee.mode), position=out.knee.position))
                if run.loop.sensing_time_s >= run.loop.duration_s:
                    break
    finally:
        unsubscribe()
    if run is None:
        raise ControlRunError("no telemetry from the armed boards")
    run.command_lags = lags
    return run


def run_udp(
    controller: str,
    task: str,
    options: ControllerOptions | None = None,
    *,
    scenario: str = "stand",
    keep_series: bool = False,
) -> dict[str, Any]:
    """``run_udp_async`` on a fresh event loop."""
    coro = run_udp_async(controller, task, options, scenario=scenario, keep_series=keep_series)
    return asyncio.run(coro)
