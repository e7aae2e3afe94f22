"""``jimi bench stop``: how fast every board stops with 10,000 setpoints queued ahead of STOP.

The emulator runs in its own process (a board is another machine). Each trial arms every
board, floods each with ``queued`` position setpoints (holding the present position, so
nothing moves) in one burst, then sends STOP to all boards at once and times, on the host's
monotonic clock, until the last board's ACK arrives (``stop_latency_ms``) and until the
boards' own time of handling it (``board_stop_ms``, from the ACK's header). The STOP comes
from a socket that carries nothing else (``StopButton``), so the figure is the board's, not
the host's telemetry backlog. A trial counts as stopped when every board acknowledged the
STOP and then sent telemetry showing it disarmed with Emerg. Stop latched. A fifth of the
trials also send STOP to the main port (the flood's port) for comparison: the path the
STOP-only port exists to avoid.
"""

from __future__ import annotations

import asyncio
import socket
import tempfile
import time
from dataclasses import replace
from typing import Any

from bench.wire import HALF_MS_PER_S, cpu_seconds, emulator_records
from drivers.client import BoardClient, BoardNetwork, ClientOptions
from drivers.errors import DriverError, ProtocolError
from drivers.messages import Ack, ErrorCode, Fault, InputMode, MotorState, MsgType, Packet, Request
from drivers.protocol import decode, encode

_ARMED = int(MotorState.ARMED)
_ESTOP = int(Fault.EMERGENCY_STOP)


def _percentiles(samples_ms: list[float]) -> dict[str, float]:
    ordered = sorted(samples_ms)
    if not ordered:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    n = len(ordered)
    return {
        "p50": ordered[n // 2],
        "p99": ordered[min(n - 1, (n * 99) // 100)],
        "max": ordered[-1],
    }


async def _stopped_frame(client: BoardClient, after_us: int, timeout_s: float) -> int | None:
    """The board time of the first frame sent after ``after_us`` (strictly), if it shows the board
    disarmed with Emerg. Stop latched; None otherwise."""
    deadline = time.monotonic() + timeout_s
    async with client.frames() as stream:
        while (left := deadline - time.monotonic()) > 0:
            try:
                async with asyncio.timeout(left):
                    frame = await anext(stream)
            except TimeoutError:
                return None
            t = frame.telemetry
            if frame.board_time_us > after_us:
                stopped = not t.motor_state & _ARMED and bool(t.faults & _ESTOP)
                return frame.board_time_us if stopped else None
    return None


async def _arm(client: BoardClient) -> None:
    await client.clear_faults()
    await client.move()


class StopButton:
    """A host of its own that only sends STOP (an emergency-stop panel on the network).

    Its socket carries nothing else, so an ACK is read the moment it arrives rather than
    behind the console's telemetry backlog; the ACK's header holds the board's own time of
    the STOP (the emulator's board clock is this host's monotonic clock).
    """

    def __init__(self, host: str) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self._seq = 0

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def _drain(self) -> None:
        """Drop what queued up since the last STOP. A board makes every sender a telemetry
        subscriber, so between trials this socket fills with frames nobody reads; a full
        buffer would drop the next ACK and the STOP would wait for a resend."""
        while True:
            try:
                self.sock.recv(2048)
            except BlockingIOError:
                return

    async def stop_all(
        self, addresses: list[tuple[str, int]], resend_s: float = 0.02, tries: int = 25
    ) -> tuple[float, float, dict[tuple[str, int], int]] | None:
        """STOP every address at once: (ms until the last ACK, ms until the last board's
        own time of handling it, each address's board time of it [us]), or None when some
        board never acknowledged."""
        loop = asyncio.get_running_loop()
        waiting: dict[int, tuple[str, int]] = {}
        self._drain()
        start_us = time.monotonic_ns() // 1000
        t0 = time.perf_counter()
        handled: dict[tuple[str, int], int] = {}
        for address in addresses:
            self._seq += 1
            waiting[self._seq] = address
        for _ in range(tries):
            for rid, address in waiting.items():
                packet = Packet(0, rid, time.monotonic_ns() // 1000, Request(MsgType.STOP, rid))
                self.sock.sendto(encode(packet), address)
            deadline = time.perf_counter() + resend_s
            while waiting and (left := deadline - time.perf_counter()) > 0:
                try:
                    async with asyncio.timeout(left):
                        data = await loop.sock_recv(self.sock, 2048)
                except TimeoutError:
                    break
                try:
                    answer = decode(data, from_board=True)
                except ProtocolError:
                    continue
                message = answer.message
                if not isinstance(message, Ack) or message.for_type != MsgType.STOP:
                    continue
                address = waiting.pop(message.request_id, None)
                if address is not None:
                    if message.status != ErrorCode.OK:
                        return None
                    handled[address] = answer.timestamp_us
            if not waiting:
                board_ms = (max(handled.values()) - start_us) / 1e3
                return (time.perf_counter() - t0) * 1e3, board_ms, handled
        return None


async def _trial(
    clients: list[BoardClient], button: StopButton, addresses: list[tuple[str, int]], queued: int
) -> tuple[float, float] | None:
    """One flood and STOP: (ack ms, board ms), or None if a board did not report stopped."""
    await asyncio.gather(*(_arm(c) for c in clients))
    for client in clients:
        frame = client.latest or await client.next_frame()
        position = frame.telemetry.position
        for _ in range(queued):
            client.command(InputMode.POSITION, position=position)
    timing = await button.stop_all(addresses)
    if timing is None:
        return None
    ack_ms, board_ms, handled = timing
    # Every frame a board sends after it handled the STOP must show it stopped.
    seen = await asyncio.gather(
        *(_stopped_frame(c, handled[a], 2.0) for c, a in zip(clients, addresses, strict=True))
    )
    return None if None in seen else (ack_ms, board_ms)


async def _measure(
    records: list[dict[str, Any]], trials: int, queued: int, period: int, host: str
) -> dict[str, Any]:
    network = await BoardNetwork.open(host)
    # STOP retried at 100 ms, as the console does: a lost STOP shows up in the figures.
    options = ClientOptions(request_timeout_s=0.1, retries=5)
    clients = []
    try:
        for rec in records:
            client = network.board(
                rec["host"], int(rec["port"]), name=rec["board"], options=options,
                stop_port=int(rec["stop_port"]),
            )  # fmt: skip
            client.start()
            clients.append(client)
        for client in clients:
            config = await client.request_config()
            # A long watchdog: the flood's burst blocks this loop for a while.
            await client.write_config(
                replace(config, enable_bcast=1, bcast_period=period, watchdog_ms=2000)
            )
        button = StopButton(host)
        paths = {
            "priority": [(r["host"], int(r["stop_port"])) for r in records],
            "main": [(r["host"], int(r["port"])) for r in records],
        }
        acks: dict[str, list[float]] = {"priority": [], "main": []}
        boards: dict[str, list[float]] = {"priority": [], "main": []}
        runs = {"priority": 0, "main": 0}
        try:
            for k in range(trials):
                for path, addresses in paths.items():
                    if path == "main" and k >= max(1, trials // 5):
                        continue  # the slow path's figure needs fewer trials
                    runs[path] += 1
                    timing = await _trial(clients, button, addresses, queued)
                    if timing is not None:
                        acks[path].append(timing[0])
                        boards[path].append(timing[1])
                    # Let the rest of the flood drain (ignored: the boards are disarmed).
                    await asyncio.sleep(0.05)
        finally:
            button.close()
        applied = [c.counters().last_command_applied for c in clients]
    finally:
        await network.close()
    return {
        "stop_latency_ms": _percentiles(acks["priority"]),
        "board_stop_ms": _percentiles(boards["priority"]),
        "stopped_trials": len(acks["priority"]),
        "main_port_stop_latency_ms": _percentiles(acks["main"]),
        "main_port_board_stop_ms": _percentiles(boards["main"]),
        "main_port_trials": runs["main"],
        "main_port_stopped_trials": len(acks["main"]),
        "last_command_applied": applied,
    }


def run_stop_bench(
    boards: int = 2,
    trials: int = 100,
    queued: int = 10_000,
    rate_hz: float = 1000.0,
    host: str = "127.0.0.1",
) -> dict[str, Any]:
    """STOP latency over ``trials`` trials with ``queued`` setpoints queued on each board,
    the boards broadcasting telemetry at ``rate_hz`` (the host reads that backlog too)."""
    if not 1 <= boards <= 16:
        raise DriverError(f"--boards must be in 1..16, got {boards}")
    if not 1 <= trials <= 10_000:
        raise DriverError(f"trials must be in 1..10000, got {trials}")
    if not 0 <= queued <= 100_000:
        raise DriverError(f"queued setpoints must be in 0..100000, got {queued}")
    if not host.startswith("127."):
        raise DriverError(f"the stop bench only runs on loopback, got {host}")
    period = round(HALF_MS_PER_S / rate_hz) if rate_hz > 0 else 0
    if not 1 <= period <= 2000:
        raise DriverError(f"--rate must be in 1..2000 Hz, got {rate_hz}")
    with tempfile.TemporaryDirectory() as flash_dir:
        proc, records = emulator_records(boards, host, flash_dir)
        try:
            cpu_before = cpu_seconds(proc.pid)
            host_cpu, wall = time.process_time(), time.perf_counter()
            result = asyncio.run(_measure(records, trials, queued, period, host))
            host_cpu, wall = time.process_time() - host_cpu, time.perf_counter() - wall
            cpu_after = cpu_seconds(proc.pid)
        finally:
            proc.end()
    emulator_cpu = (
        cpu_after - cpu_before if cpu_before is not None and cpu_after is not None else None
    )
    return {
        "boards": boards,
        "trials": trials,
        "queued_per_board": queued,
        "telemetry_hz": HALF_MS_PER_S / period,
        **result,
        "elapsed_s": wall,
        "host_cpu_s": host_cpu,
        "emulator_cpu_s": emulator_cpu,
    }
