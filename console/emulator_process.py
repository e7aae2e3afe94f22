"""The console's own emulator (``jimi console`` without ``--boards``) in a process of its own.

In the console's process the emulator's real-time loop shared one interpreter lock with the
console's event loop, the 3D twin and the motion-capture threads. Each waited for the others,
the 2 kHz physics fell behind and resynced, and the boards' 1 kHz telemetry reached the
console at 641-995 frames/s with no browser open (``jimi bench embedded``). In its own
process the emulator is a pair of boards on the network, as the robot is, and the console
reads every frame.

The child sends what the console needs once, at start: the boards' endpoints and STOP ports,
the observer's truth, and where its motion capture goes. It then serves until the console
says stop or goes away: it watches its end of the pipe, so a console killed outright does not
leave an orphan emulator driving the robot.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Final

from backend.observer import ObserverParams
from console.child_pipe import end_child, first_message
from console.errors import ConsoleError

#: How long the emulator may take to start (imports of MuJoCo and pinocchio included) [s].
START_TIMEOUT_S: Final = 60.0
#: How often the child looks at its pipe for a stop, or for the console's end [s].
WATCH_PERIOD_S: Final = 0.2


class EmulatorProcessError(ConsoleError):
    """The console's emulator process failed to start (says why)."""

    def __init__(self, message: str) -> None:
        super().__init__("EMULATOR_PROCESS", message)


@dataclass(frozen=True, slots=True)
class EmulatorReady:
    """What the child reports once its boards are up."""

    endpoints: tuple[tuple[str, str, int], ...]
    """(board, host, port) of each board."""
    stop_endpoints: tuple[tuple[str, str, int], ...]
    """(board, host, STOP-only port) of each board, in the same order."""
    truth: tuple[ObserverParams, ...]
    """The observer's belief equal to the emulator's truth (bench only; else empty)."""
    mocap: tuple[str, int] | None
    """Where its motion capture goes for the hop panel (robot scenarios; else None)."""
    twin_mocap: tuple[str, int] | None
    """Where its copy for the 3D twin goes (robot scenarios; else None)."""


def _stopped(conn: Connection) -> bool:
    """True once the console asked to stop or its end of the pipe is gone."""
    try:
        return conn.poll(WATCH_PERIOD_S) and conn.recv() == "stop"
    except (EOFError, OSError):
        return True


def _serve(
    conn: Connection, scenario: str, flash_dir: str | None, stand_height_m: float | None
) -> None:
    """The child: serve the scenario's boards until told to stop or orphaned."""
    # Ctrl-C reaches the whole process group: the console decides when its emulator stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.ExitStack() as stack:
        try:
            from console.hop_panel_mocap import embed_mocap
            from console.hop_setup import SCENARIOS, hop_params
            from console.observer import emulator_truth
            from sim.server import EmulatorServer

            server = EmulatorServer(
                scenario=scenario,
                host="127.0.0.1",
                # Ephemeral UDP ports: a `jimi emulate` on 17000 keeps running undisturbed.
                port=0,
                flash_dir=Path(flash_dir) if flash_dir is not None else None,
                stand_height_m=stand_height_m,
                # The robot scenarios are set up for the hop panel: springs at 20 mm pretension.
                params=hop_params() if scenario in SCENARIOS else None,
            )
            embedded = embed_mocap(server) if scenario in SCENARIOS else None
            if embedded is not None:
                stack.callback(embedded.close)  # after the server has stopped (LIFO)
            stack.enter_context(server)
            ready = EmulatorReady(
                endpoints=tuple(server.endpoints),
                stop_endpoints=tuple(server.stop_endpoints),
                truth=emulator_truth(server),
                mocap=embedded.address if embedded is not None else None,
                twin_mocap=embedded.twin_address if embedded is not None else None,
            )
        except Exception as err:  # the console shows it: a child's traceback would be lost
            conn.send({"error": f"{type(err).__name__}: {err}"})
            return
        conn.send(ready)
        # A loop that died leaves nothing to serve: the child ends and its boards go silent.
        while server.running and not _stopped(conn):
            pass


class EmulatorProcess:
    """A context manager: the console's emulated boards served by a child process on
    loopback (``ready`` says where, once entered)."""

    def __init__(
        self,
        scenario: str,
        flash_dir: Path | None,
        stand_height_m: float | None = None,
    ) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process holding sockets and threads
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_serve,
            args=(child, scenario, str(flash_dir) if flash_dir else None, stand_height_m),
            name="jimi-emulator",
            daemon=True,
        )
        self._child_conn = child
        self._ready: EmulatorReady | None = None

    @property
    def ready(self) -> EmulatorReady:
        """Where the boards are (``EmulatorProcessError`` before the child started)."""
        if self._ready is None:
            raise EmulatorProcessError("the emulator process has not started")
        return self._ready

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        return self._process.pid

    @property
    def exitcode(self) -> int | None:
        """The child's exit code once it has ended (0: it stopped when asked)."""
        return self._process.exitcode

    def start(self) -> None:
        """Start the child (idempotent); ``wait_ready`` waits for its boards. Started early,
        it imports and builds its plant while this process does its own imports."""
        if self._process.pid is None:
            self._process.start()
            # The child holds its own copy now: ours would keep its pipe open after it died.
            self._child_conn.close()

    def wait_ready(self) -> EmulatorReady:
        """Start the child if needed and wait until its boards are up
        (``EmulatorProcessError`` if it fails, says something else, or stays silent)."""
        if self._ready is not None:
            return self._ready
        self.start()
        first = first_message(
            self._process, self._conn, "the emulator", START_TIMEOUT_S, EmulatorProcessError
        )
        if not isinstance(first, EmulatorReady):
            self.close()
            raise EmulatorProcessError(f"the emulator sent {first!r} instead of its boards")
        self._ready = first
        return first

    def __enter__(self) -> EmulatorProcess:
        self.wait_ready()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Ask the child to stop its boards and wait for it (idempotent)."""
        if not self._conn.closed:
            with contextlib.suppress(OSError):  # it has gone already
                self._conn.send("stop")
        end_child(self._process, self._conn)
