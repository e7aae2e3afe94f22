"""The emulator on the wire: one UDP socket per board and a real-time loop thread.

Board ``i`` listens on ``port + i`` (or on its own ephemeral port when ``port`` is 0). One
thread runs every board's control tick and the physics step at ``physics_hz``, locked to
the host's monotonic clock by deadlines (``next += dt``): it waits for the next deadline in
``select`` on all sockets, so a datagram - above all a STOP - is handled the moment it
arrives rather than at the next tick. A loop more than 50 ms behind resyncs and counts an
overrun instead of racing to catch up forever.

Each board also listens on a STOP-only port (``stop_endpoints``): a STOP sent there never
waits behind, or is dropped with, a flood of queued datagrams on the board's main port. It
is read before the main sockets at every wake-up and between small batches of a drain
(docs/protocol.md, "STOP ahead of a full queue").
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Final

from drivers.messages import MsgType
from drivers.protocol import MAX_DATAGRAM
from sim.clock import ManualClock, MonotonicClock
from sim.control import FirmwareConstants
from sim.emulator import Emulator
from sim.errors import SimError
from sim.firmware import Address, Firmware
from sim.params import TrueParams
from sim.scenarios import ScenarioOptions, get_scenario

#: Resync instead of catching up when the loop is this far behind [ns].
MAX_LAG_NS: Final = 50_000_000
#: Datagrams read from one socket per wake-up, so a flood cannot starve the physics.
_DRAIN_MAX: Final = 256
_RECV_BYTES: Final = 4 * MAX_DATAGRAM
_RCVBUF_BYTES: Final = 1 << 20
#: Datagrams handled from a main socket between two looks at the STOP-only sockets.
_STOP_POLL_EVERY: Final = 16
#: With a fixed base port, board i's STOP-only port is ``port + STOP_PORT_OFFSET + i``.
STOP_PORT_OFFSET: Final = 1000
_STOP_TYPE: Final = int(MsgType.STOP)
#: A step starting this late after its deadline opens a stall in ``stalls()`` [ns].
STALL_NS: Final = 5_000_000
#: Stalls kept (the oldest are forgotten).
_STALLS_KEPT: Final = 4096


@dataclass(frozen=True, slots=True)
class Stall:
    """A stretch of steps that started late, or one step that ran so long that the loop
    resynced: the loop was starved (host load, the GIL)."""

    deadline_ns: int
    """Deadline of its first late (or overlong) step (monotonic) [ns]."""
    late_ns: int
    """The loop ran behind from ``deadline_ns`` to ``deadline_ns + late_ns`` at least [ns]."""
    overrun: bool
    """The loop fell more than ``MAX_LAG_NS`` behind in it and resynced."""

    @property
    def end_ns(self) -> int:
        """When the loop had caught up with this stall's first deadline [ns]."""
        return self.deadline_ns + self.late_ns


@dataclass(frozen=True, slots=True)
class LoopStats:
    """How well the loop keeps real time (a snapshot)."""

    steps: int
    """Physics steps taken."""
    elapsed_s: float
    """Wall time since start."""
    dt_us: float
    """The step period."""
    step_mean_us: float
    """Mean compute time of one step (every board's tick, telemetry, physics)."""
    step_max_us: float
    late_mean_us: float
    """Mean delay of a step's start after its deadline."""
    late_max_us: float
    overruns: int
    """Times the loop fell more than 50 ms behind and resynced."""
    rx_datagrams: int
    rx_errors: int
    stop_port_stops: int
    """STOPs that came in on a STOP-only port (handled ahead of the main ports)."""
    stop_port_refused: int
    """Datagrams on a STOP-only port that were not a STOP (dropped unread)."""
    tx_errors: int
    loop_errors: int
    """Exceptions caught around a step (the loop kept running)."""
    last_loop_error: str

    @property
    def load(self) -> float:
        """Fraction of each period spent computing (1.0: no margin left)."""
        return self.step_mean_us / self.dt_us if self.dt_us else 0.0


class _SocketSender:
    """A board's ``send``: sendto on its socket, errors counted, never raised."""

    __slots__ = ("errors", "sock")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.errors = 0

    def __call__(self, data: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            # A full buffer or an unreachable host loses this datagram only, as UDP does.
            self.errors += 1


class EmulatorServer:
    """Emulated boards of a scenario, served over UDP on IPv4 (a context manager).

    ``realtime=False`` steps as fast as the CPU allows on a simulated clock: watchdogs and
    timestamps then follow simulated time, for throughput runs rather than live hosts.
    ``stand_height_m`` clamps the ``stand`` scenario's body at that hip height (other
    scenarios refuse it). ``noise_seed`` draws the boards' current-sensor noise anew (see
    ``Emulator``); None keeps every run's noise the same.
    """

    def __init__(
        self,
        scenario: str = "bench",
        host: str = "127.0.0.1",
        port: int = 17000,
        count: int = 1,
        params: TrueParams | None = None,
        flash_dir: Path | None = Path(".jimi") / "flash",
        physics_hz: float = 2000.0,
        realtime: bool = True,
        constants: FirmwareConstants | None = None,
        stand_height_m: float | None = None,
        noise_seed: int | None = None,
    ) -> None:
        # One socket per board: a robot scenario has several boards for count=1.
        boards = len(get_scenario(scenario).board_names(count))
        last = port + STOP_PORT_OFFSET + boards - 1
        if not 0 <= port <= 65535 or (port and last > 65535):
            raise SimError(f"ports {port}..{last} do not fit in 0..65535")
        self.host = host
        self.realtime = realtime
        self._sockets: list[socket.socket] = []
        self._stop_sockets: list[socket.socket] = []
        binding = port
        try:
            for k in range(boards):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sockets.append(sock)
                # Room for a burst of commands, so a STOP behind them is not dropped.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
                binding = port + k if port else 0
                sock.bind((host, binding))
                sock.setblocking(False)
            for k in range(boards):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._stop_sockets.append(sock)
                binding = port + STOP_PORT_OFFSET + k if port else 0
                sock.bind((host, binding))
                sock.setblocking(False)
        except OSError as err:
            self._close_sockets()
            raise SimError(f"cannot bind UDP {host}:{binding}: {err}") from err
        self._senders = [_SocketSender(s) for s in self._sockets]
        # Real time: datagrams are handled and replies stamped on the host's monotonic clock;
        # telemetry is stamped with the deadline of the step that sampled it, so stamps stay
        # one broadcast period apart while the loop catches up (a resync shows as a pause).
        self._sample_clock = ManualClock(time.monotonic_ns())
        try:
            self.emulator = Emulator(
                scenario,
                count=count,
                params=params,
                flash_dir=flash_dir,
                physics_hz=physics_hz,
                clock=MonotonicClock() if realtime else None,
                sample_clock=self._sample_clock if realtime else None,
                senders=self._senders,
                constants=constants,
                options=ScenarioOptions(stand_height_m=stand_height_m),
                noise_seed=noise_seed,
            )
        except BaseException:
            self._close_sockets()
            raise
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._started_ns = 0
        self._steps = 0
        self._step_ns = 0
        self._step_max_ns = 0
        self._late_ns = 0
        self._late_max_ns = 0
        self._overruns = 0
        self._rx = 0
        self._rx_errors = 0
        self._stop_refused = 0
        self._stop_rx = 0
        self._loop_errors = 0
        self._last_error = ""
        # Entries [deadline_ns, late_ns, overrun]; the last one grows while a stall lasts.
        self._stalls: deque[list[int]] = deque(maxlen=_STALLS_KEPT)
        self._in_stall = False

    # ------------------------------------------------------------------ public surface
    @property
    def endpoints(self) -> list[tuple[str, str, int]]:
        """(board name, host, port) of every board, with the ports actually bound."""
        return [
            (name, self.host, sock.getsockname()[1])
            for name, sock in zip(self.emulator.names, self._sockets, strict=True)
        ]

    @property
    def stop_endpoints(self) -> list[tuple[str, str, int]]:
        """(board name, host, STOP-only port) of every board, in the order of ``endpoints``."""
        return [
            (name, self.host, sock.getsockname()[1])
            for name, sock in zip(self.emulator.names, self._stop_sockets, strict=True)
        ]

    @property
    def running(self) -> bool:
        """True while the loop thread runs (False before start, after stop or if it died)."""
        return self._thread is not None and self._thread.is_alive() and not self._stopping

    def firmware(self, name: str) -> Firmware:
        """The emulated board ``name`` (reading its state and counters is thread-safe)."""
        return self.emulator.firmware(name)

    def start(self) -> None:
        """Start the loop thread."""
        if self._thread is not None:
            raise SimError("the emulator server was already started; build a new one")
        if not self._sockets or self._sockets[0].fileno() < 0:
            raise SimError("the emulator server is closed")
        self._started_ns = time.monotonic_ns()
        self._thread = threading.Thread(target=self._run, name="jimi-emulator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop, wait for it and close the sockets (idempotent)."""
        self._stopping = True
        if self._thread is not None:
            self._thread.join()
        self._close_sockets()

    def __enter__(self) -> EmulatorServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def stats(self) -> LoopStats:
        """Real-time statistics of the loop so far."""
        steps = self._steps
        elapsed = (time.monotonic_ns() - self._started_ns) / 1e9 if self._started_ns else 0.0
        return LoopStats(
            steps=steps,
            elapsed_s=elapsed,
            dt_us=self.emulator.dt_ns / 1000.0,
            step_mean_us=self._step_ns / steps / 1000.0 if steps else 0.0,
            step_max_us=self._step_max_ns / 1000.0,
            late_mean_us=self._late_ns / steps / 1000.0 if steps else 0.0,
            late_max_us=self._late_max_ns / 1000.0,
            overruns=self._overruns,
            rx_datagrams=self._rx,
            rx_errors=self._rx_errors,
            stop_port_stops=self._stop_rx,
            stop_port_refused=self._stop_refused,
            tx_errors=sum(s.errors for s in self._senders),
            loop_errors=self._loop_errors,
            last_loop_error=self._last_error,
        )

    def stalls(self) -> tuple[Stall, ...]:
        """The loop's recent stalls (steps started over 5 ms late), oldest first."""
        # list() of a deque is one C call under the GIL: a consistent snapshot.
        return tuple(Stall(d, late, bool(over)) for d, late, over in list(self._stalls))

    def _note_lateness(self, deadline_ns: int, late_ns: int) -> None:
        if late_ns < STALL_NS:
            self._in_stall = False
        elif self._in_stall:
            # The same stall goes on: it ends when the loop is back on its deadlines.
            stall = self._stalls[-1]
            stall[1] = deadline_ns + late_ns - stall[0]
        else:
            self._in_stall = True
            self._stalls.append([deadline_ns, late_ns, 0])

    def _note_overrun(self, deadline_ns: int, end_ns: int) -> None:
        # A step that ran long puts the loop behind without any step starting late (the
        # resync puts the next one on time): it is a stall too, ending when the step did.
        if self._in_stall:
            stall = self._stalls[-1]
            stall[1] = max(stall[1], end_ns - stall[0])
            stall[2] = 1
        else:
            self._stalls.append([deadline_ns, end_ns - deadline_ns, 1])
        self._in_stall = False

    @property
    def sample_time_us(self) -> float:
        """The deadline of the step running or last run [us]: the clock telemetry is stamped
        with (behind the host's while the loop catches up), read beside the plant's state."""
        return self._sample_clock.now_ns / 1000.0

    # ----------------------------------------------------------------------- the loop
    def _close_sockets(self) -> None:
        for sock in (*self._sockets, *self._stop_sockets):
            sock.close()

    def _run(self) -> None:
        emulator = self.emulator
        main = self._sockets
        stops = self._stop_sockets
        sockets = [*stops, *main]
        board_of = {sock.fileno(): k for k, sock in enumerate(main)}
        dt_ns = emulator.dt_ns
        clock = time.monotonic_ns
        wait = select.select
        realtime = self.realtime
        sample_clock = self._sample_clock
        next_ns = clock() + dt_ns
        while not self._stopping:
            now = clock()
            timeout = (next_ns - now) / 1e9 if realtime and next_ns > now else 0.0
            try:
                readable, _, _ = wait(sockets, [], [], timeout)
            except (OSError, ValueError) as err:  # a socket closed under us: stop cleanly
                self._loop_errors += 1
                self._last_error = f"select: {err}"
                return
            if realtime:
                # Whatever arrived by now is read below, before the next tick.
                emulator.listened(clock())
            if readable:
                # STOP-only sockets first, then the main ones (which look again as they go).
                self._poll_stops()
                for sock in readable:
                    board = board_of.get(sock.fileno())
                    if board is not None:
                        self._drain(sock, board)
            start = clock()
            if realtime and start < next_ns:
                continue
            sample_clock.now_ns = next_ns
            late = start - next_ns if realtime else 0
            # Before the step: whoever sees what this step does (a late watchdog trip) finds
            # the stall that made it late already recorded.
            if late >= STALL_NS or self._in_stall:
                self._note_lateness(next_ns, late)
            try:
                emulator.step()
            except Exception as err:  # a bug in one step must not stop the boards
                self._loop_errors += 1
                self._last_error = f"{type(err).__name__}: {err}"
            end = clock()
            spent = end - start
            self._steps += 1
            self._step_ns += spent
            self._late_ns += late
            if spent > self._step_max_ns:
                self._step_max_ns = spent
            if late > self._late_max_ns:
                self._late_max_ns = late
            next_ns += dt_ns
            if end - next_ns > MAX_LAG_NS:
                self._overruns += 1
                self._note_overrun(next_ns - dt_ns, end)
                next_ns = end + dt_ns

    def _poll_stops(self) -> None:
        receive = self.emulator.receive
        for board, sock in enumerate(self._stop_sockets):
            while True:
                try:
                    data, addr = sock.recvfrom(_RECV_BYTES)
                except BlockingIOError:
                    break
                except OSError:
                    self._rx_errors += 1
                    break
                self._rx += 1
                # STOP only: any other message there would jump the queue it must wait in.
                if len(data) > 3 and data[3] == _STOP_TYPE:
                    self._stop_rx += 1
                    receive(board, data, addr)
                else:
                    self._stop_refused += 1

    def _drain(self, sock: socket.socket, board: int) -> None:
        receive = self.emulator.receive
        for n in range(_DRAIN_MAX):
            if n and n % _STOP_POLL_EVERY == 0:
                self._poll_stops()
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except BlockingIOError:
                return
            except OSError:
                self._rx_errors += 1
                return
            self._rx += 1
            receive(board, data, addr)
