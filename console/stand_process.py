"""The stand's emulator in a process of its own, for the UDP runs of ``jimi control``.

In the controller's process the emulator's Python loop would share one interpreter lock with
the controller, and on a busy machine each starves the other (telemetry then arrives in
bursts, ten times slower than real time). In its own process it is a separate board on the
network, as a real stand is. The stand's instruments (the force plate's normal force and the
pusher of the ``push`` task) are shared through three floats of shared memory, copied every
half millisecond by a second thread beside the emulator's loop.
"""

from __future__ import annotations

import multiprocessing as mp
from multiprocessing.connection import Connection
from multiprocessing.sharedctypes import SynchronizedArray
from types import TracebackType
from typing import Any, Final

import numpy as np

from console.child_pipe import end_child, first_message
from console.emulator_process import START_TIMEOUT_S
from console.errors import ConsoleError

#: Copy period of the instruments [s].
INSTRUMENT_PERIOD_S: Final = 0.0005


class StandProcessError(ConsoleError):
    """The stand's emulator process failed to start or to answer."""

    def __init__(self, message: str) -> None:
        super().__init__("STAND_PROCESS", message)


def _serve(
    conn: Connection, shared: SynchronizedArray[float], stop: Any, scenario: str, hz: float
) -> None:
    """The child: serve the boards, mirror the instruments until ``stop``, report stats."""
    from console.stand_run import StandInstruments, stand_plant
    from sim.server import EmulatorServer

    try:
        server = EmulatorServer(scenario, host="127.0.0.1", port=0, flash_dir=None, physics_hz=hz)
        instruments = StandInstruments(stand_plant(server.emulator))
    except Exception as err:  # the parent shows it: a child's traceback would be lost
        conn.send({"error": f"{type(err).__name__}: {err}"})
        return
    with server:
        conn.send({"endpoints": server.endpoints})
        while not stop.wait(INSTRUMENT_PERIOD_S):
            shared[0] = instruments.normal_force_n()
            instruments.push(np.array([shared[1], shared[2]]))
        stats = server.stats()
    conn.send(
        {
            "overruns": stats.overruns,
            "late_max_us": stats.late_max_us,
            "step_mean_us": stats.step_mean_us,
            "loop_errors": stats.loop_errors,
        }
    )


class StandProcess:
    """A context manager: the stand's boards served by a child process on loopback."""

    def __init__(self, scenario: str, physics_hz: float) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process holding sockets and threads
        self._conn, child = ctx.Pipe()
        self._shared = ctx.Array("d", 3)
        self._stop = ctx.Event()
        self._process = ctx.Process(
            target=_serve,
            args=(child, self._shared, self._stop, scenario, physics_hz),
            name="jimi-stand",
            daemon=True,
        )
        self.endpoints: list[tuple[str, str, int]] = []
        """(board, host, port) of each board once started."""
        self.stats: dict[str, Any] = {}
        """The emulator loop's statistics, after the block."""

    def __enter__(self) -> StandProcess:
        self._process.start()
        first = first_message(
            self._process, self._conn, "the stand emulator", START_TIMEOUT_S, StandProcessError
        )
        self.endpoints = [tuple(e) for e in first["endpoints"]]
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._conn.poll(10.0):
            self.stats = self._conn.recv()
        self._end()

    def _end(self) -> None:
        self._stop.set()
        end_child(self._process, self._conn)

    def normal_force_n(self) -> float:
        """The plate's normal force on the foot, as last copied [N]."""
        return float(self._shared[0])

    def push(self, force_xz_n: np.ndarray) -> None:
        """Ask for a world (x, z) push on the foot [N]."""
        self._shared[1] = float(force_xz_n[0])
        self._shared[2] = float(force_xz_n[1])
