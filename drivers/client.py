"""The asyncio board client: one UDP socket (``BoardNetwork``) serving any number of boards.

``BoardNetwork`` only moves bytes and routes datagrams by source address; each
``BoardClient`` owns one board's state: the latest telemetry frame, the request/answer
bookkeeping with retry and timeout, the heartbeat while it holds the board, and counters.
No datagram, however malformed, raises out of the receive path.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import socket
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterable
from dataclasses import dataclass

from drivers.counters import (
    Arrival,
    ClientCounters,
    LatencyStats,
    RejectCounter,
    SequenceTracker,
)
from drivers.errors import BoardRefused, BoardTimeout, DriverError, ProtocolError
from drivers.frozen import quick_constructor
from drivers.messages import (
    Ack,
    BoardConfig,
    BoardInfo,
    Command,
    ConfigReport,
    ConfigRequest,
    ConfigWrite,
    ErrorCode,
    Heartbeat,
    InputMode,
    Message,
    MsgType,
    Packet,
    Request,
    Telemetry,
)
from drivers.protocol import U32, decode, encode

Address = tuple[str, int]
#: A clock returning microseconds; the default is the host's monotonic clock.
Clock = Callable[[], int]


def _next_u32(counter: itertools.count[int]) -> int:
    """The next non-zero u32 of a counter (0 means "none" on the wire)."""
    value = next(counter) & U32
    return value or next(counter) & U32


def resolve_host(host: str) -> str:
    """An IPv4 literal for host, as datagrams report their source (so routing matches)."""
    try:
        return socket.gethostbyname(host)
    except OSError as err:
        raise DriverError(f"cannot resolve board host {host!r}: {err}") from err


def monotonic_us() -> int:
    """The host's monotonic clock in microseconds (shared by processes on one machine)."""
    return time.monotonic_ns() // 1000


@dataclass(frozen=True, slots=True)
class TelemetryFrame:
    """One telemetry frame as it arrived: the board's values and both clocks."""

    board: str
    """Name the client knows the board by."""
    seq: int
    board_time_us: int
    """The board's timestamp from the header."""
    host_time_us: int
    """Host monotonic time at arrival."""
    telemetry: Telemetry


_new_frame = quick_constructor(TelemetryFrame)  # one per datagram (drivers.frozen)


@dataclass(frozen=True, slots=True)
class ClientOptions:
    """Timing of a board client."""

    request_timeout_s: float = 0.1
    """Wait this long for an answer before re-sending."""
    retries: int = 3
    """Re-sends after the first try."""
    listen_heartbeat_s: float = 0.5
    """Heartbeat period while only listening (keeps the telemetry subscription alive)."""
    hold_heartbeat_fraction: float = 0.1
    """While holding, heartbeat every this fraction of the board's watchdog timeout: ten per
    timeout, so that only about eight lost in a row trip the board (at 5 % loss, 20 +- 10 ms
    delay and a 100 ms timeout, at most 1e-5 expected trips in 10 minutes; a fifth allowed
    up to 1.8)."""
    stream_queue: int = 256
    """Frames buffered per ``frames()`` consumer before the oldest are dropped."""
    backlog_wait_s: float = 2.0
    """After the last try's timeout, wait up to this long more for the answer while the
    socket still holds datagrams this host has not read: it may be queued behind telemetry
    that a stalled loop fell behind on. Re-sends keep their schedule."""

    def __post_init__(self) -> None:
        if not self.request_timeout_s > 0:
            raise DriverError(f"request_timeout_s must be > 0, got {self.request_timeout_s}")
        if not 0 <= self.retries <= 20:
            raise DriverError(f"retries must be in [0, 20], got {self.retries}")
        if not self.listen_heartbeat_s > 0:
            raise DriverError(f"listen_heartbeat_s must be > 0, got {self.listen_heartbeat_s}")
        if not 0 < self.hold_heartbeat_fraction <= 0.5:
            raise DriverError(
                f"hold_heartbeat_fraction must be in (0, 0.5], got {self.hold_heartbeat_fraction}"
            )
        if self.stream_queue < 1:
            raise DriverError(f"stream_queue must be >= 1, got {self.stream_queue}")
        if not 0 <= self.backlog_wait_s <= 60:
            raise DriverError(f"backlog_wait_s must be in [0, 60], got {self.backlog_wait_s}")


#: Datagrams read per wake-up before yielding to the loop. Small: after a stall the boards'
#: backlog arrives at once, and each frame runs its inline flows (~50 us), so a batch bounds
#: how long anything else on the loop waits (64 made 3-6 ms pauses; 4 keeps them under 2 ms).
_READ_BATCH = 4
_RECV_BYTES = 2048
#: Room for bursts from many boards at kHz rates (the OS may cap it lower).
_RCVBUF_BYTES = 4 << 20


class BoardNetwork:
    """One UDP socket shared by the clients of many boards.

    The socket is read directly from the event loop's reader callback, draining every
    datagram that is waiting per wake-up: asyncio's datagram transport reads one per loop
    iteration, which costs a loop round trip per telemetry frame.
    """

    def __init__(self, sock: socket.socket, clock: Clock = monotonic_us) -> None:
        self._sock: socket.socket | None = sock
        self._clock = clock
        self._clients: dict[Address, BoardClient] = {}
        self._loop = asyncio.get_running_loop()
        self.unknown_source = 0
        """Datagrams from addresses no client was made for."""
        self.socket_errors = 0
        """Send or receive errors the socket reported (each datagram lost alone)."""
        self._drain_waiters: list[asyncio.Future[None]] = []
        self._loop.add_reader(sock.fileno(), self._readable)

    @classmethod
    async def open(
        cls, local_host: str = "0.0.0.0", local_port: int = 0, clock: Clock = monotonic_us
    ) -> BoardNetwork:
        """Bind the socket and start receiving."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            sock.bind((local_host, local_port))
        except OSError as err:
            sock.close()
            raise DriverError(f"cannot bind UDP {local_host}:{local_port}: {err}") from err
        return cls(sock, clock)

    @property
    def local_address(self) -> Address:
        """Where the socket is bound."""
        if self._sock is None:
            raise DriverError("the network is closed")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _readable(self) -> None:
        sock = self._sock
        if sock is None:
            return
        for _ in range(_READ_BATCH):
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except BlockingIOError:
                if self._drain_waiters:
                    self._drained()
                return
            except OSError:
                # e.g. an ICMP error queued on the socket: that datagram is gone, go on.
                self.socket_errors += 1
                continue
            self._datagram(data, addr)
        if self._drain_waiters and not self._unread():
            self._drained()  # emptied by the batch's last read: no wake-up would tell

    def _drained(self) -> None:
        """The socket was found empty: every datagram that arrived before now was read."""
        waiters, self._drain_waiters = self._drain_waiters, []
        for waiter in waiters:
            if not waiter.done():
                waiter.set_result(None)

    def _unread(self) -> bool:
        """True while the socket holds a datagram this host has not read yet."""
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.recv(1, socket.MSG_PEEK)
        except BlockingIOError:
            return False
        except OSError:
            return True  # a queued error: the reader takes it, and what is behind it
        return True

    async def caught_up(self, timeout_s: float) -> bool:
        """Wait until every datagram that has arrived by now was read and handled (at once
        when none is waiting); False if that took over ``timeout_s``."""
        if not self._unread():
            return True
        waiter = self._loop.create_future()
        self._drain_waiters.append(waiter)
        try:
            async with asyncio.timeout(timeout_s):
                await waiter
        except TimeoutError:
            return False
        finally:
            if not waiter.done():
                waiter.cancel()
            with contextlib.suppress(ValueError):
                self._drain_waiters.remove(waiter)  # not left behind under a lasting backlog
        return True

    def board(
        self,
        host: str,
        port: int,
        *,
        name: str | None = None,
        options: ClientOptions | None = None,
        stop_port: int | None = None,
    ) -> BoardClient:
        """The client of the board at host:port (made on first use).

        ``stop_port``: the board's STOP-only port, if it has one; STOP goes there first.
        """
        for what, value in (("board port", port), ("STOP port", stop_port)):
            if value is not None and not 0 < value < 65536:
                raise DriverError(f"{what} must be in 1..65535, got {value}")
        addr = (resolve_host(host), port)
        client = self._clients.get(addr)
        if client is None:
            client = BoardClient(self, addr, name or f"{host}:{port}", options or ClientOptions())
            self._clients[addr] = client
        if stop_port is not None:
            client.stop_address = (addr[0], stop_port)
            # A board may answer a STOP from that port: route it to the same client.
            self._clients.setdefault(client.stop_address, client)
        return client

    @property
    def clients(self) -> tuple[BoardClient, ...]:
        """Every board client of this network."""
        return tuple(self._clients.values())

    def now_us(self) -> int:
        """The network's clock."""
        return self._clock()

    def send(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False when the OS refused it (counted, as a lost datagram).

        Raises DriverError only when the network is closed.
        """
        if self._sock is None:
            raise DriverError("the network is closed")
        try:
            self._sock.sendto(data, addr)
        except OSError:
            self.socket_errors += 1
            return False
        return True

    def _datagram(self, data: bytes, addr: Address) -> None:
        arrival = self._clock()
        client = self._clients.get(addr)
        if client is None:
            self.unknown_source += 1
            return
        client._receive(data, arrival)

    async def close(self) -> None:
        """Stop every client's heartbeat and close the socket."""
        for client in self._clients.values():
            await client.close()
        sock, self._sock = self._sock, None
        if sock is not None:
            self._loop.remove_reader(sock.fileno())
            sock.close()
        self._drained()  # nothing more will be read

    async def __aenter__(self) -> BoardNetwork:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


class FrameStream:
    """An async iterator of one client's telemetry frames with a bounded latest-wins buffer."""

    def __init__(self, client: BoardClient, size: int) -> None:
        self._client = client
        self._queue: asyncio.Queue[TelemetryFrame] = asyncio.Queue(size)

    def __aiter__(self) -> FrameStream:
        return self

    async def __anext__(self) -> TelemetryFrame:
        return await self._queue.get()

    async def aclose(self) -> None:
        """Stop receiving frames."""
        with contextlib.suppress(ValueError):
            self._client._streams.remove(self._queue)

    async def __aenter__(self) -> FrameStream:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()


class BoardClient:
    """Everything the console knows about one board and every way to talk to it."""

    def __init__(
        self, network: BoardNetwork, addr: Address, name: str, options: ClientOptions
    ) -> None:
        self.network = network
        self.address = addr
        self.name = name
        self.options = options
        self.latest: TelemetryFrame | None = None
        """The newest telemetry frame (None until the first arrives)."""
        self.config: BoardConfig | None = None
        """The config the board last reported or acknowledged."""
        self.info: BoardInfo | None = None
        """The board's identity, once requested."""
        self.stop_address: Address | None = None
        """The board's STOP-only port, if it has one (see ``BoardNetwork.board``)."""
        self._board_id = 0
        self._seq = itertools.count(1)
        self._request_ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[Message]] = {}
        self._answered_at: dict[int, float] = {}
        """perf_counter() when each pending request's answer was read (popped by the request)."""
        self._streams: list[asyncio.Queue[TelemetryFrame]] = []
        self._callbacks: list[Callable[[TelemetryFrame], object]] = []
        self._callback_errors = 0
        self._tracker = SequenceTracker()
        self._rejects = RejectCounter()
        self._rtt: deque[float] = deque(maxlen=1024)
        self._heartbeat: asyncio.Task[None] | None = None
        self._wake = asyncio.Event()
        self._closed = False
        self._holding = False
        self._frames = 0
        self._requests = 0
        self._retries = 0
        self._timeouts = 0
        self._refused = 0
        self._unexpected = 0
        self._commands = 0
        self._last_command_seq = 0
        self._stream_drops = 0

    # -- receiving -------------------------------------------------------------------------

    def _receive(self, data: bytes, arrival_us: int) -> None:
        try:
            packet = decode(data, from_board=True)
        except ProtocolError as err:
            self._rejects.add(err.reason)
            return
        arrival = self._tracker.accept(packet.seq, packet.timestamp_us, arrival_us)
        if arrival is Arrival.DUPLICATE:
            return
        self._board_id = packet.board_id
        message = packet.message
        if isinstance(message, Telemetry):
            # Only the newest frame may become the latest; a late one is counted and dropped.
            if arrival is Arrival.NEW:
                self._on_telemetry(packet, message, arrival_us)
            return
        if isinstance(message, ConfigReport):
            self.config = message.config
        elif isinstance(message, BoardInfo):
            self.info = message
        request_id = getattr(message, "request_id", 0)
        future = self._pending.pop(request_id, None)
        if future is None or future.done():
            self._unexpected += 1
            return
        self._answered_at[request_id] = time.perf_counter()
        future.set_result(message)

    def _on_telemetry(self, packet: Packet, telemetry: Telemetry, arrival_us: int) -> None:
        self._frames += 1
        frame = _new_frame(self.name, packet.seq, packet.timestamp_us, arrival_us, telemetry)
        self.latest = frame
        for callback in self._callbacks:
            try:
                callback(frame)
            except Exception:  # a consumer's bug must not stop the link
                self._callback_errors += 1
        for queue in self._streams:
            if queue.full():
                queue.get_nowait()
                self._stream_drops += 1
            queue.put_nowait(frame)

    def subscribe(self, callback: Callable[[TelemetryFrame], object]) -> Callable[[], None]:
        """Call ``callback(frame)`` in the receive path for every new frame (the low-latency
        path: no task switch). A callback that raises is counted and skipped, never fatal.

        Returns a function that unsubscribes.
        """
        self._callbacks.append(callback)

        def unsubscribe() -> None:
            with contextlib.suppress(ValueError):
                self._callbacks.remove(callback)

        return unsubscribe

    def frames(self) -> FrameStream:
        """Every telemetry frame from this call on; a slow consumer skips the oldest (counted).

        The stream is registered at once, so no frame between this call and the first
        ``anext`` is missed. Close it (``aclose`` or ``async with``) when done.
        """
        stream = FrameStream(self, self.options.stream_queue)
        self._streams.append(stream._queue)
        return stream

    async def next_frame(self, timeout_s: float = 1.0) -> TelemetryFrame:
        """Wait for the next telemetry frame."""
        async with self.frames() as stream:
            try:
                return await asyncio.wait_for(anext(stream), timeout_s)
            except TimeoutError as err:
                raise BoardTimeout(f"no telemetry from {self.name} within {timeout_s} s") from err

    # -- sending ---------------------------------------------------------------------------

    def _send(self, message: Message, to: Address | None = None) -> int:
        seq = _next_u32(self._seq)
        packet = Packet(self._board_id, seq, self.network.now_us(), message)
        self.network.send(encode(packet), to or self.address)
        return seq

    async def _request(
        self,
        make: Callable[[int], Message],
        what: str,
        copies: int = 1,
        ahead: Address | None = None,
    ) -> Message:
        request_id = _next_u32(self._request_ids)
        message = make(request_id)
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Message] = loop.create_future()
        self._pending[request_id] = future
        self._requests += 1
        try:
            for attempt in range(self.options.retries + 1):
                if attempt:
                    self._retries += 1
                sent = time.perf_counter()
                if ahead is not None:
                    # The priority port first: it is never queued behind a flood.
                    self._send(message, ahead)
                for _ in range(copies if attempt == 0 else 1):
                    self._send(message)
                try:
                    # The shield keeps the future for the next try when this one times out.
                    async with asyncio.timeout(self.options.request_timeout_s):
                        answer = await asyncio.shield(future)
                except TimeoutError:
                    if attempt < self.options.retries:
                        continue  # re-send on time: a lost request is mended at once
                    # After the last try, a loop that fell behind may not have read the answer
                    # yet (it can queue behind telemetry): wait for it or for the backlog to
                    # be read, whichever comes first.
                    if not await self._behind_backlog(future):
                        break
                    answer = future.result()
                # When the answer was read, not when this task resumed (after a backlog wait).
                self._rtt.append((self._answered_at.pop(request_id, sent) - sent) * 1e6)
                return answer
        finally:
            self._pending.pop(request_id, None)
            if not future.done():
                future.cancel()
        self._timeouts += 1
        tries = self.options.retries + 1
        raise BoardTimeout(
            f"{what} to {self.name}: no answer after {tries} tries "
            f"of {self.options.request_timeout_s * 1000:.0f} ms (the last one waited up to "
            f"{self.options.backlog_wait_s * 1000:.0f} ms more while this host's socket held "
            "unread datagrams)"
        )

    async def _behind_backlog(self, future: asyncio.Future[Message]) -> bool:
        """Wait for ``future`` until every datagram that arrived by now was read (at most
        ``backlog_wait_s``); True if the answer came."""
        drained = asyncio.ensure_future(self.network.caught_up(self.options.backlog_wait_s))
        try:
            either: set[asyncio.Future[Message] | asyncio.Future[bool]] = {future, drained}
            await asyncio.wait(either, return_when=asyncio.FIRST_COMPLETED)
        finally:
            drained.cancel()
        return future.done() and not future.cancelled()

    async def _acked(
        self,
        make: Callable[[int], Message],
        what: str,
        copies: int = 1,
        ahead: Address | None = None,
    ) -> Ack:
        answer = await self._request(make, what, copies, ahead)
        if not isinstance(answer, Ack):
            raise DriverError(f"{what}: expected ACK, got {type(answer).__name__}")
        if answer.status != ErrorCode.OK:
            self._refused += 1
            try:
                detail = ErrorCode(answer.status).describe(answer.field_name)
            except ValueError:
                detail = f"unknown error code {answer.status}"
            raise BoardRefused(what, answer.status, answer.field_name, detail)
        return answer

    async def request_config(self) -> BoardConfig:
        """Ask the board for its config and return it (also kept as ``config``)."""
        answer = await self._request(ConfigRequest, "config request")
        if not isinstance(answer, ConfigReport):
            raise DriverError(f"config request: expected CONFIG, got {type(answer).__name__}")
        return answer.config

    async def write_config(self, config: BoardConfig) -> None:
        """Write the whole config; raises BoardRefused (config unchanged on the board)."""
        await self._acked(lambda rid: ConfigWrite(rid, config), "config write")
        self.config = config

    async def request_info(self) -> BoardInfo:
        """Ask the board for its name and firmware version."""
        answer = await self._request(lambda rid: Request(MsgType.INFO_REQUEST, rid), "info request")
        if not isinstance(answer, BoardInfo):
            raise DriverError(f"info request: expected BOARD_INFO, got {type(answer).__name__}")
        return answer

    async def move(self) -> None:
        """Arm the board and become its holder; heartbeats keep its watchdog fed from now on."""
        # Hold from the moment the MOVE leaves: when the board arms but its ACK is lost, the
        # re-sent MOVE comes a request timeout later, which may exceed the watchdog, and the
        # board must be fed meanwhile (a holding heartbeat feeds nothing on a board that did
        # not arm, or that another host holds).
        self._holding = True
        # The heartbeat loop may be asleep for a listening period longer than the watchdog.
        self._wake.set()
        try:
            await self._acked(lambda rid: Request(MsgType.MOVE, rid), "MOVE")
        except BaseException:
            self._holding = False
            raise

    async def stop(self) -> None:
        """Emergency stop: to the STOP-only port if known, two copies to the main port, then
        retried until acknowledged."""
        self._holding = False
        # Two copies up front: on a lossy link the first may be the one lost.
        await self._acked(
            lambda rid: Request(MsgType.STOP, rid), "STOP", copies=2, ahead=self.stop_address
        )

    async def clear_faults(self) -> None:
        """Clear latched faults (refused while a cause persists)."""
        await self._acked(lambda rid: Request(MsgType.CLEAR_FAULTS, rid), "clear faults")

    async def save_flash(self) -> None:
        """Make the board store its config in flash."""
        await self._acked(lambda rid: Request(MsgType.SAVE_FLASH, rid), "save to flash")

    async def load_flash(self) -> None:
        """Make the board reload its config from flash."""
        await self._acked(lambda rid: Request(MsgType.LOAD_FLASH, rid), "load from flash")
        self.config = None

    def command(
        self,
        mode: InputMode,
        *,
        position: int = 0,
        torque_nm: float = 0.0,
        pwm_offset: int = 0,
    ) -> int:
        """Send a setpoint (no answer; telemetry's last_cmd_seq tells when it was applied).

        Returns the command's sequence number.
        """
        seq = self._send(Command(int(mode), position, torque_nm, pwm_offset))
        self._commands += 1
        self._last_command_seq = seq
        return seq

    def heartbeat(self) -> None:
        """Send one heartbeat now (holding, it feeds the board's watchdog)."""
        self._send(Heartbeat(hold=self._holding))

    # -- lifetime --------------------------------------------------------------------------

    def start(self) -> None:
        """Subscribe to telemetry and keep heartbeats going until ``close``."""
        self._closed = False
        if self._heartbeat is None or self._heartbeat.done():
            self._heartbeat = asyncio.get_running_loop().create_task(
                self._heartbeats(), name=f"heartbeat {self.name}"
            )

    def release(self) -> None:
        """Stop feeding the watchdog faster than the listening rate (the board will time out)."""
        self._holding = False

    @property
    def holding(self) -> bool:
        """True after a MOVE until STOP or release."""
        return self._holding

    async def _heartbeats(self) -> None:
        while not self._closed:
            try:
                self.heartbeat()
            except DriverError:
                return
            period = self.options.listen_heartbeat_s
            if self._holding:
                watchdog_ms = self.config.watchdog_ms if self.config else 100
                period = min(period, watchdog_ms / 1000 * self.options.hold_heartbeat_fraction)
            # asyncio.timeout, not wait_for: on 3.11 wait_for swallows a cancel that lands as
            # the wake-up does (MOVE then close), and this task would never end.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(period):
                    await self._wake.wait()
            self._wake.clear()

    async def close(self) -> None:
        """Stop the heartbeat task and fail pending requests."""
        self._closed = True
        task, self._heartbeat = self._heartbeat, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for future in self._pending.values():
            if not future.done():
                future.cancel()
        self._pending.clear()

    def counters(self) -> ClientCounters:
        """A snapshot of this link's counters."""
        tracker = self._tracker
        latest = self.latest
        return ClientCounters(
            frames=self._frames,
            lost=tracker.lost,
            duplicates=tracker.duplicates,
            reordered=tracker.reordered,
            resets=tracker.resets,
            malformed=self._rejects.total,
            malformed_by_reason=self._rejects.items(),
            requests=self._requests,
            retries=self._retries,
            timeouts=self._timeouts,
            refused=self._refused,
            unexpected=self._unexpected,
            commands_sent=self._commands,
            last_command_seq=self._last_command_seq,
            last_command_applied=latest.telemetry.last_cmd_seq if latest else 0,
            stream_drops=self._stream_drops,
            callback_errors=self._callback_errors,
            rtt_us=LatencyStats.of(self._rtt),
        )


@contextlib.asynccontextmanager
async def connect(
    host: str, port: int, *, name: str | None = None, options: ClientOptions | None = None
) -> AsyncIterator[BoardClient]:
    """A client of one board on a network of its own, listening until the block ends."""
    local = "127.0.0.1" if resolve_host(host).startswith("127.") else "0.0.0.0"
    network = await BoardNetwork.open(local)
    try:
        client = network.board(host, port, name=name, options=options)
        client.start()
        yield client
    finally:
        await network.close()


async def stop_boards(clients: Iterable[BoardClient]) -> dict[str, DriverError]:
    """STOP every board at once, so a board that does not answer (or whose answer waits
    behind a backlog) delays none of the others; the boards whose STOP failed, by name.
    Anything but a driver error is raised once all were tried."""
    clients = list(clients)
    results = await asyncio.gather(*(c.stop() for c in clients), return_exceptions=True)
    failed: dict[str, DriverError] = {}
    for client, result in zip(clients, results, strict=True):
        if isinstance(result, DriverError):
            failed[client.name] = result
        elif isinstance(result, BaseException):
            raise result
    return failed
