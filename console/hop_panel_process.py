"""The hop panel's controller in a process of its own.

In the console's process the balance controller shared the event loop and one interpreter
lock with the websocket, the 3D twin, the observers and the scope: it ticked 540-740 times
a second instead of 1000, a quarter to almost half of the frames were more than 3 ms old
when read, and the free robot fell in some panel runs that ``jimi hop`` over UDP hops
through (docs/console.md, "The hop panel", has the figures). Here the controller
is a host of its own on the boards' network, as ``jimi hop``'s is: its own ``BoardClient``s
(its own UDP socket), its own motion-capture socket, its own loop. The console keeps
writing the boards' config and clearing their faults, watches their telemetry as before,
and STOPs them when the run ends (as the controller itself does first).

The child MOVEs the boards, so it is their holder: its POSITION commands and heartbeats feed
their watchdogs. A STOP from anyone disarms them, and the console then tells the child to
end. The console refuses its own MOVE, setpoints and config for the hopping boards (a board
refuses them from a host that is not its holder anyway).

The pipe carries little, and the child never blocks on it while it controls: it sends its
start, then one batch of plot samples and counters per ``poll`` the console sends (so at most
one is in flight whatever the console's loop is doing), the moment its run ends, and its
report after it STOPped the boards. A child whose console is gone (its pipe closed, or
SIGTERM) ends the run and STOPs the boards itself: no controller outlives its console.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Final

from console.boards import BoardEndpoint
from console.child_pipe import end_child, first_message
from console.hop_panel_run import Columns, HopSpec, PanelHop, empty_columns
from console.hop_setup import HopRunError, hop_controller, hop_params, open_mocap_socket
from drivers.client import BoardClient, BoardNetwork, ClientOptions, stop_boards

#: How long the child may take to build the controller, reach the boards and MOVE them [s].
START_TIMEOUT_S: Final = 60.0
#: How long a first telemetry frame of each board may take in the child [s].
FIRST_FRAME_S: Final = 3.0
#: How long the report may take after the run ended [s].
REPORT_TIMEOUT_S: Final = 30.0
#: How long an ended child waits for the console's ``close`` before it exits anyway [s].
CLOSE_WAIT_S: Final = 10.0
#: How long a child told to end may take to exit before it is terminated [s].
END_WAIT_S: Final = 5.0
#: How often the child's loop looks whether its run ended [s].
_WATCH_S: Final = 0.01
#: The end of a run whose controller's process died (its exit code is added once reaped).
_DIED: Final = "the hop controller's process ended"
#: The end of the run when the console went away (the child STOPs the boards then).
ORPHANED: Final = "the console went away: the hop controller stopped the boards"


@dataclass(frozen=True, slots=True)
class HopBoards:
    """Where the child finds the boards, as the console's hub reaches them."""

    bind_host: str
    """The address the child's UDP socket binds to (the console's own choice)."""
    knee: BoardEndpoint
    """Where the Knee board listens (its STOP-only port included)."""
    hip: BoardEndpoint
    """Where the Hip board listens."""
    options: ClientOptions
    """The console's client timing, for the child's clients."""
    mocap: tuple[str, int]
    """Where the motion-capture datagrams arrive (the child listens there while it runs)."""


@dataclass(frozen=True, slots=True)
class HopStarted:
    """The child's first message: both boards are armed and held by it."""

    pid: int
    """The child's process id."""
    counters: dict[str, Any]
    """The run's counters at its start (the page shows them until the first poll)."""


@dataclass(frozen=True, slots=True)
class HopProgress:
    """The child's answer to a ``poll``: what its run gathered since the last."""

    plot: Columns
    """Plot samples (``PLOT_COLUMNS``) since the last answer."""
    energy: Columns
    """Per-hop energies (``ENERGY_COLUMNS``) since the last answer."""
    counters: dict[str, Any]
    """The run's counters now (``PanelHop.counters_json``)."""


@dataclass(frozen=True, slots=True)
class HopEnded:
    """Sent the moment the run ended, before the boards are STOPped and the report built:
    the console STOPs them too, at once, and shows the end."""

    reason: str
    """Why the run ended."""
    fell: bool
    """Whether it ended in a fall (or a board's fault)."""


@dataclass(frozen=True, slots=True)
class HopFinished:
    """The child's last message: its last samples and its report."""

    plot: Columns
    """The plot samples not yet sent."""
    energy: Columns
    """The per-hop energies not yet sent."""
    counters: dict[str, Any]
    """The run's final counters."""
    stop_failed: dict[str, str]
    """The boards whose STOP from the child was not acknowledged, with why."""
    report: dict[str, Any]
    """The ``jimi hop`` report of the run (``PanelHop.report``)."""


# -- the child -------------------------------------------------------------------------------


def _child(conn: Connection, spec: HopSpec, boards: HopBoards) -> None:
    """The child process: build the controller, MOVE the boards, hop until ended."""
    # Ctrl-C reaches the whole process group: the console decides when its run ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        asyncio.run(_hop(conn, spec, boards))
    except Exception as err:  # the console shows it: a child's traceback would be lost
        with contextlib.suppress(OSError):
            conn.send({"error": f"{type(err).__name__}: {err}"})


async def _hop(conn: Connection, spec: HopSpec, boards: HopBoards) -> None:
    loop = asyncio.get_running_loop()
    run: PanelHop | None = None
    asked_end: str | None = None
    orphaned = False
    closed = asyncio.Event()

    def end(reason: str) -> None:
        nonlocal asked_end
        asked_end = asked_end or reason
        if run is not None:
            run.end(reason)

    def orphan() -> None:
        # The console is gone (its pipe closed) or ends us (SIGTERM): nobody else will STOP.
        nonlocal orphaned
        orphaned = True
        end(ORPHANED)
        closed.set()

    def on_message() -> None:
        try:
            while conn.poll():
                message = conn.recv()
                if message == "poll":
                    if run is not None and run.ended is None:
                        plot, energy = run.take_plot()
                        conn.send(HopProgress(plot, energy, run.counters_json()))
                elif isinstance(message, tuple) and message[0] == "end":
                    end(str(message[1]))
                elif message == "close":
                    closed.set()
        except (EOFError, OSError):
            loop.remove_reader(conn.fileno())
            orphan()

    # From the start: a console that goes away while this one builds and MOVEs is noticed.
    loop.add_reader(conn.fileno(), on_message)
    loop.add_signal_handler(signal.SIGTERM, orphan)
    sea = hop_params().hyposea
    ctrl = hop_controller(spec.scenario, sea, spec.command, None)
    network = await BoardNetwork.open(boards.bind_host)
    clients: tuple[BoardClient, ...] = ()
    sock = None
    moved = stopped = False
    try:
        sock = open_mocap_socket(boards.mocap, "the hop controller")
        knee, hip = (
            network.board(e.host, e.port, name=name, options=boards.options, stop_port=e.stop_port)
            for name, e in (("Knee", boards.knee), ("Hip", boards.hip))
        )
        clients = (knee, hip)
        for client in clients:
            client.start()  # its first heartbeat subscribes this process to the telemetry
        deadline = loop.time() + FIRST_FRAME_S
        while knee.latest is None or hip.latest is None:
            if asked_end is not None:
                break
            if loop.time() > deadline:
                silent = [c.name for c in clients if c.latest is None]
                raise HopRunError(f"no telemetry from {', '.join(silent)} in {FIRST_FRAME_S:g} s")
            await asyncio.sleep(0.005)
        if asked_end is not None:
            with contextlib.suppress(OSError):
                conn.send({"error": f"ended before it held the boards: {asked_end}"})
            return
        moved = True  # from the MOVE on: a MOVE whose ACK was lost may have armed a board
        await asyncio.gather(knee.move(), hip.move())
        while True:  # motion capture from before the start is stale
            try:
                sock.recv(256)
            except BlockingIOError:
                break
        run = PanelHop(spec, ctrl, knee, hip, sea, sock)
        run.start()
        if asked_end is not None:
            run.end(asked_end)
        conn.send(HopStarted(os.getpid(), run.counters_json()))
        wall0, cpu0 = time.monotonic(), time.process_time()
        while run.ended is None:
            await asyncio.sleep(_WATCH_S)
        wall_s, cpu_s = time.monotonic() - wall0, time.process_time() - cpu0
        if not orphaned:
            conn.send(HopEnded(run.ended, run.fell))  # the console STOPs too, at once
        # No command leaves after the run ended. STOPped here, before the report (which
        # takes a while after a long run), the boards never wait for their watchdogs.
        failed = await stop_boards(clients)
        stopped = True
        if orphaned:
            return
        report = await asyncio.to_thread(run.report)
        report["controller_process"] = {"pid": os.getpid(), "cpu_s": cpu_s, "wall_s": wall_s}
        plot, energy = run.take_plot()
        conn.send(
            HopFinished(
                plot, energy, run.counters_json(), {n: str(e) for n, e in failed.items()}, report
            )
        )
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(CLOSE_WAIT_S):
                await closed.wait()  # the console has what it needs
    finally:
        if moved and not stopped:
            # Whatever failed after the MOVE, the boards are not left armed on a setpoint.
            with contextlib.suppress(Exception):
                await stop_boards(clients)
        if sock is not None:
            sock.close()
        await network.close()


# -- the console's side ----------------------------------------------------------------------


class HopProcess:
    """One hop run whose controller runs in a child process (the console's side of it).

    ``ended``, ``end``, ``take_plot``, ``counters_json`` and ``report`` are what the panel
    reads, as of a run in its own loop; ``start``, ``report`` and ``abandon`` are awaited.
    One task reaps the child, whichever of them comes to it first (``_reap``).
    """

    def __init__(self, spec: HopSpec, boards: HopBoards) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process holding sockets and threads
        self.spec = spec
        self._conn, child = ctx.Pipe()
        self._child_conn = child
        self._process = ctx.Process(
            target=_child, args=(child, spec, boards), name="jimi-hop-controller", daemon=True
        )
        self.ended: str | None = None
        """Why the run ended (None while it runs)."""
        self.fell = False
        """Whether the controller said the run ended in a fall or a fault."""
        self.stop_failed: dict[str, str] = {}
        """Boards whose STOP from the controller was not acknowledged, with why."""
        self._plot, self._energy = empty_columns()
        self._counters: dict[str, Any] = {}
        self._polled = False
        self._died = False
        self._error: str | None = None
        self._starting: asyncio.Future[Any] | None = None
        """``first_message`` in its thread while the child starts (it reads the pipe)."""
        self._finished: asyncio.Future[HopFinished | None] | None = None
        self._reading = False
        self._reaper: asyncio.Task[None] | None = None

    @property
    def pid(self) -> int | None:
        """The controller's process id (None before it started)."""
        return self._process.pid

    async def start(self) -> None:
        """Start the child and wait until it holds both boards (``HopRunError`` if it
        fails, with its reason; a start that fails or is cancelled ends and reaps the child,
        which STOPs the boards itself if it had MOVEd them)."""
        try:
            self._process.start()
            self._child_conn.close()  # the child holds its own copy: ours would hide its end
            self._starting = asyncio.ensure_future(
                asyncio.to_thread(
                    first_message,
                    self._process,
                    self._conn,
                    "the hop controller",
                    START_TIMEOUT_S,
                    HopRunError,
                )
            )
            first = await asyncio.shield(self._starting)
            if not isinstance(first, HopStarted):
                raise HopRunError(f"the hop controller sent {first!r} instead of its start")
        except BaseException:
            if self._process.pid is not None and self._process.is_alive():
                self._process.terminate()  # SIGTERM: it STOPs what it MOVEd, then exits
            if self._starting is not None:
                # Its thread reads the pipe until the child has gone: only then is it closed.
                with contextlib.suppress(BaseException):
                    await self._starting
            await self._reap()
            raise
        self._counters = first.counters
        loop = asyncio.get_running_loop()
        self._finished = loop.create_future()
        loop.add_reader(self._conn.fileno(), self._on_message)
        self._reading = True

    def _on_message(self) -> None:
        try:
            while self._conn.poll():
                message = self._conn.recv()
                if isinstance(message, HopProgress):
                    self._polled = False
                    self._take(message.plot, message.energy, message.counters)
                elif isinstance(message, HopEnded):
                    self.fell = self.fell or message.fell
                    if self.ended is None:
                        self.ended = message.reason
                elif isinstance(message, HopFinished):
                    self._take(message.plot, message.energy, message.counters)
                    self.stop_failed = message.stop_failed
                    self._settle(message)
                    return
                elif isinstance(message, dict) and "error" in message:
                    self._error = str(message["error"])
                    if self.ended is None:
                        self.ended = f"the hop controller failed: {self._error}"
        except (EOFError, OSError):
            # Not joined here: that would block the console's loop. ``report`` says the code.
            self._died = True
            if self.ended is None:
                self.ended = _DIED
            self._settle(None)

    def _take(self, plot: Columns, energy: Columns, counters: dict[str, Any]) -> None:
        for key, values in plot.items():
            self._plot[key].extend(values)
        for key, values in energy.items():
            self._energy[key].extend(values)
        self._counters = counters

    def _settle(self, finished: HopFinished | None) -> None:
        self._stop_reading()
        if self._finished is not None and not self._finished.done():
            self._finished.set_result(finished)

    def end(self, reason: str) -> bool:
        """Tell the controller to end now (False if the run had ended already). Commands it
        sent before it reads this still reach the boards; the STOP that follows disarms them."""
        if self.ended is not None:
            return False
        self.ended = reason
        with contextlib.suppress(OSError):
            self._conn.send(("end", reason))
        return True

    def take_plot(self) -> tuple[Columns, Columns]:
        """The plot samples and per-hop energies received since the last call; asks the
        controller for the next batch (one request in flight at most)."""
        plot, energy = self._plot, self._energy
        self._plot, self._energy = empty_columns()
        if self.ended is None and not self._polled and self._reading:
            with contextlib.suppress(OSError):
                self._conn.send("poll")
                self._polled = True
        return plot, energy

    def counters_json(self) -> dict[str, Any]:
        """The controller's last counters (ticks, skipped frames, motion capture, phase)."""
        return {**self._counters, "ended": self.ended, "controller_pid": self.pid}

    async def report(self) -> dict[str, Any]:
        """The run's report once it has ended (the child then exits and is reaped)."""
        finished = None
        if self._finished is not None:
            with contextlib.suppress(TimeoutError):
                finished = await asyncio.wait_for(asyncio.shield(self._finished), REPORT_TIMEOUT_S)
        await self._reap()
        if self._died and self.ended == _DIED:
            self.ended += f" (exit code {self._process.exitcode})"
        if finished is None:
            cause = f"; it failed: {self._error}" if self._error else ""
            return {"fell": self.fell, "error": f"no report: {self.ended}{cause}"}
        return finished.report

    async def abandon(self, reason: str) -> None:
        """The console is stopping: end the run, have the child STOP the boards if it MOVEd
        them, and reap it (also while it is still starting)."""
        self.end(reason)
        if self._process.pid is None:
            return
        if self._finished is None:
            # Still starting: ``start``'s thread reads the pipe. The child ends on the
            # message (STOPping the boards if it MOVEd); ``start`` then reaps it. One that
            # does not end in time is terminated, which ends ``start``'s wait too.
            if self._starting is not None:
                done, _ = await asyncio.wait({self._starting}, timeout=END_WAIT_S)
                if not done and self._process.is_alive():
                    self._process.terminate()
            return
        self._settle(None)  # nobody waits for a report that will not come
        # Closing our end makes the child an orphan: it STOPs the boards and exits.
        self._conn.close()
        await self._reap()

    def _stop_reading(self) -> None:
        """No more messages from the child in this loop (before its pipe is closed)."""
        if self._reading:
            self._reading = False
            asyncio.get_running_loop().remove_reader(self._conn.fileno())

    async def _reap(self) -> None:
        """Let the child exit and reap it, in one task whoever asks (idempotent)."""
        self._stop_reading()
        if self._reaper is None:
            self._reaper = asyncio.ensure_future(asyncio.to_thread(self._close))
        await asyncio.shield(self._reaper)

    def _close(self) -> None:
        """Blocking (run in a thread, by ``_reap`` only): tell the child to close, wait for
        it (terminate, then kill, if it does not exit) and close the pipe."""
        if not self._conn.closed:
            with contextlib.suppress(OSError):
                self._conn.send("close")
        end_child(self._process, self._conn)
