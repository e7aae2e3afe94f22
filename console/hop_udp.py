"""``jimi hop`` over UDP: the emulator in a child process in real time, the controller here.

The child (``_plant_process``) serves the boards with ``EmulatorServer`` on loopback, pumps
the motion capture (``sim.mocap.MocapSender``) from its loop after every physics step, and
records the plant's truth for the report; this process holds one ``BoardClient`` per board
and runs the controller on their telemetry as it arrives. Two processes, because the
emulator's real-time loop and a Python controller at 1 kHz would share one interpreter lock
otherwise.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import socket
import time
from multiprocessing.connection import Connection
from typing import Any, Final

from backend.balance.controller import HopController
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.metrics import HopRecorder
from backend.balance.state import Phase
from console.hop_run import FALLEN_HIP_Z_M, PlantTruth
from console.hop_setup import HopRunError, check_run, hop_board_config, hop_controller, hop_params
from console.hop_tick import HopTick
from drivers.client import BoardClient, BoardNetwork, TelemetryFrame, stop_boards
from drivers.messages import Fault
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapSender, MocapSettings
from sim.server import EmulatorServer

#: Time allowed for the emulator process to come up (imports MuJoCo and builds the plant).
_START_TIMEOUT_S: Final = 60.0
#: The child records the plant every this many physics steps (500 Hz at 2 kHz): recording
#: costs as much as a physics step, and the real-time loop has no time to spare.
_RECORD_EVERY: Final = 4
_RECORD_HZ: Final = 500.0
#: The run ends with a STOP of our own: that latched bit is not a failure.
_OUR_STOP: Final = int(Fault.EMERGENCY_STOP)


def _plant_process(scenario: str, mocap_port: int, seed: int, conn: Connection) -> None:
    """Child process: the emulator over UDP in real time, the motion capture pumped from its
    loop, and the plant's truth recorded at 1 kHz for the report until told to stop."""
    server = EmulatorServer(scenario, host="127.0.0.1", port=0, params=hop_params(), flash_dir=None)
    emulator = server.emulator
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    recorder = HopRecorder(
        rate_hz=1.0 / (_RECORD_EVERY * plant.dt), mass_kg=float(plant.model.body_subtreemass[1])
    )
    truth = PlantTruth(emulator, plant, recorder)
    sender = MocapSender(plant.body_pose, ("127.0.0.1", mocap_port), MocapSettings(seed=seed))
    step = emulator.step
    measured_step = truth.step  # the motors' power over every step that is recorded
    steps = 0
    recording = False
    hip_low = False

    def step_and_watch() -> None:
        # Runs in the server's loop thread, after every physics step.
        nonlocal steps, hip_low
        if recording:
            measured_step()
        else:
            step()
        steps += 1
        sender.pump(time.monotonic_ns())
        if recording and steps % _RECORD_EVERY == 0 and truth.record() < FALLEN_HIP_Z_M:
            hip_low = True

    emulator.step = step_and_watch  # type: ignore[method-assign]
    # The sockets are bound but the loop does not run yet: the robot must not stand unpowered
    # while the host connects. The host's config writes wait in the sockets until "go".
    conn.send((server.endpoints, [fw.loop.position for fw in emulator.firmwares]))
    try:
        go = conn.recv()
    except EOFError:  # the host went away before starting
        go = None
    if go != "go":
        server.stop()
        return
    with server:
        while True:
            try:
                message = conn.recv()
            except EOFError:
                break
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
            "latencies_s": list(sender.stream.latencies_s),
            "loop": {
                "overruns": stats.overruns,
                "late_max_us": stats.late_max_us,
                "step_mean_us": stats.step_mean_us,
            },
        }
    )
    conn.close()


class _UdpHop:
    """The host side over UDP: the controller's tick on both clients, and the fall flag."""

    def __init__(self, ctrl: HopController, clients: list[BoardClient], control_every: int) -> None:
        self.hop = HopTick(ctrl, clients[KNEE], clients[HIP], control_every)
        self.fallen = False

    def on_frame(self, frame: TelemetryFrame) -> None:
        """A board's frame arrived: tick once both boards have spoken since the last tick."""
        if self.hop.offer(frame):
            out, _knee, _hip = self.hop.tick()
            if out.phase is Phase.FALLEN:
                self.fallen = True


async def _host(
    endpoints: list[tuple[str, str, int]],
    positions: list[int],
    mocap_sock: socket.socket,
    conn: Connection,
    ctrl: HopController,
    seconds: float,
    control_every: int,
) -> tuple[bool, int, int]:
    network = await BoardNetwork.open("127.0.0.1")
    loop = asyncio.get_running_loop()
    try:
        clients = [network.board(host, port, name=name) for name, host, port in endpoints]
        for client in clients:
            client.start()
        writes = [
            asyncio.ensure_future(client.write_config(hop_board_config(position)))
            for client, position in zip(clients, positions, strict=True)
        ]
        await asyncio.sleep(0.01)  # the writes are on the wire before the loop starts
        conn.send("go")
        await asyncio.gather(*writes)
        await asyncio.gather(*(client.move() for client in clients))
        hop = _UdpHop(ctrl, clients, control_every)
        loop.add_reader(mocap_sock.fileno(), hop.hop.read_mocap, mocap_sock)
        for client in clients:
            client.subscribe(hop.on_frame)
        conn.send("record")
        end = loop.time() + seconds
        fell = False
        while loop.time() < end and not fell:
            await asyncio.sleep(0.25)
            conn.send("fallen?")
            plant_low = bool(conn.recv())  # always read the answer: the pipe stays in step
            fell = hop.fallen or plant_low
        loop.remove_reader(mocap_sock.fileno())
        # The emulator is stopped next anyway (its loop may be behind on a busy machine): a
        # STOP that failed is not an error of the run.
        await stop_boards(clients)
        return fell, hop.hop.ticks, hop.hop.stale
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
    check_run(scenario, seconds)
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
        endpoints, positions = parent.recv()
        ctrl = hop_controller(scenario, hop_params().hyposea, command, gait)
        wall = time.perf_counter()
        cpu = time.process_time()
        fell, ticks, stale = asyncio.run(
            _host(endpoints, positions, mocap_sock, parent, ctrl, seconds, control_every)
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
    recorder = HopRecorder(rate_hz=_RECORD_HZ, mass_kg=ctrl.dyn.total_mass_kg)
    recorder.columns = result["columns"]
    faults = result["faults"]
    report = recorder.summary(
        fell=fell or any(bits & ~_OUR_STOP for bits in faults.values()),
        spring_r_m=hop_params().hyposea.spring_r_m,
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
            "stale_frames_skipped": stale,
            "host_cpu_fraction": cpu / wall if wall > 0 else 0.0,
            "emulator_loop": result["loop"],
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
    )
    return report
