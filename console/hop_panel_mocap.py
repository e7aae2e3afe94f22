"""Motion capture for the hop panel: the embedded emulator's stream (the socket that receives
it is ``console.hop_setup.open_mocap_socket``).

With the embedded emulator (``jimi console`` without ``--boards``) the console provides the
motion capture itself: ``embed_mocap`` pumps a ``sim.mocap.MocapSender`` from the emulator's
real-time loop after every physics step (as ``jimi hop`` over UDP does in its child), aimed at
a loopback port the console then listens on, and a copy of it at a second port for the 3D
twin's body pose (console/twin_body.py). It also plays the lab's cradle: while no board
is armed the robot rests in its home pose (an unpowered leg folds, and a hop starts from
standing), so that a MOVE finds it standing, as ``jimi hop`` finds it before its loop starts.

With real boards the operator names where the motion-capture datagrams arrive
(``--mocap HOST:PORT``); without either the panel says "no motion capture" and refuses to
start.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from typing import Final

from console.errors import ConsoleError
from sim.jimi_sea_plant import JimiSeaPlant
from sim.mocap import MocapSender, MocapSettings
from sim.server import EmulatorServer

#: While no board is armed the robot is put back in its home pose every this many steps
#: (72 us each). Every step: a MOVE must find the rotors exactly where the telemetry said,
#: or the stiff hop loop (P = 1e6) trips the knee's overcurrent fault at once.
_CRADLE_EVERY: Final = 1
#: How often the twin's copy of the motion capture is pumped [ns].
_TWIN_PUMP_NS: Final = 1_000_000


@dataclass(frozen=True, slots=True)
class EmbeddedMocap:
    """The embedded emulator's motion capture: where it sends, and its senders."""

    address: tuple[str, int]
    """The loopback address the console listens on (the hop panel, while it hops)."""
    sender: MocapSender
    twin_address: tuple[str, int]
    """A second loopback address, for the 3D twin (the same frames, sent again)."""
    twin_sender: MocapSender

    def close(self) -> None:
        """Close the senders' sockets (after the emulator stopped)."""
        self.sender.close()
        self.twin_sender.close()


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
    return port


def embed_mocap(server: EmulatorServer, seed: int = 0) -> EmbeddedMocap:
    """Send the emulated robot's body pose to a free loopback port from the emulator's loop.

    Call before the server starts. Refuses a scenario without the robot (the bench).
    """
    plant = server.emulator.plant
    if not isinstance(plant, JimiSeaPlant):
        raise ConsoleError(
            "NO_ROBOT", "motion capture needs the robot scenarios (jimi, boom), not the bench"
        )
    address = ("127.0.0.1", _free_loopback_port())
    sender = MocapSender(plant.body_pose, address, MocapSettings(seed=seed))
    # Same seed: the twin's copy captures the same poses; it is pumped once a millisecond, so
    # it may deliver a frame up to a millisecond after the hop panel's copy.
    twin_address = ("127.0.0.1", _free_loopback_port())
    twin_sender = MocapSender(plant.body_pose, twin_address, MocapSettings(seed=seed))
    twin_next_ns = 0
    emulator = server.emulator
    step = emulator.step
    firmwares = emulator.firmwares
    steps = 0

    def step_and_capture() -> None:
        # Runs in the emulator's loop thread: the pose is read between steps, never torn.
        nonlocal steps, twin_next_ns
        step()
        steps += 1
        if steps % _CRADLE_EVERY == 0 and not any(fw.armed for fw in firmwares):
            plant.home()
        now = time.monotonic_ns()
        sender.pump(now)
        if now >= twin_next_ns:
            # The twin draws at 60 Hz: its copy is pumped once a millisecond, not every step.
            twin_sender.pump(now)
            twin_next_ns = now + _TWIN_PUMP_NS

    emulator.step = step_and_capture  # type: ignore[method-assign]
    return EmbeddedMocap(address, sender, twin_address, twin_sender)
