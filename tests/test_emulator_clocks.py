"""The emulator's two clocks: replies (and STOP and the watchdog) on the host's clock at the
moment of handling, telemetry on the deadline of the step it samples, so a starved loop
neither shifts STOP timing nor bunches telemetry stamps together."""

from __future__ import annotations

import itertools
import os
import socket
import time
from dataclasses import replace
from pathlib import Path

from drivers.messages import Heartbeat, MsgType, Packet, Request, Telemetry
from drivers.protocol import decode, encode
from sim.server import EmulatorServer
from tests.starve import hold_gil


def _request_later(board: tuple[str, int], delay_s: float) -> tuple[int, int]:
    """A child process that sends an INFO_REQUEST after ``delay_s`` (while this process holds
    the GIL) and reports its send time [ns] and the reply's stamp [us] on a pipe: (child pid,
    read end of the pipe)."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child never returns into pytest
        try:
            os.close(read_end)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.settimeout(2.0)
            time.sleep(delay_s)
            os.write(write_end, time.monotonic_ns().to_bytes(8, "little"))
            sock.sendto(encode(Packet(0, 1, 0, Request(MsgType.INFO_REQUEST, 7))), board)
            while True:
                packet = decode(sock.recv(4096), from_board=True)
                if not isinstance(packet.message, Telemetry):
                    os.write(write_end, packet.timestamp_us.to_bytes(8, "little"))
                    break
        finally:
            os._exit(0)
    os.close(write_end)
    return pid, read_end


def test_telemetry_stays_one_period_apart_while_replies_keep_the_real_time(
    tmp_path: Path,
) -> None:
    with EmulatorServer("bench", port=0, physics_hz=1000, flash_dir=tmp_path) as server:
        name, host, port = server.endpoints[0]
        fw = server.firmware(name)
        # Telemetry every 2 ms: what arrives during the test fits the socket's buffer.
        fw.config = replace(fw.config, bcast_period=4)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(1.0)
        try:
            sock.sendto(encode(Packet(0, 1, 0, Heartbeat(hold=False))), (host, port))
            time.sleep(0.2)  # subscribed; telemetry at the default 1 kHz
            # A request that arrives in the stall: the board handles it once the stall is over.
            sent_ns = time.monotonic_ns()
            child, pipe = _request_later((host, port), 0.015)
            stall_start, stall_end = hold_gil(30.0)
            os.waitpid(child, 0)
            report = b""
            while chunk := os.read(pipe, 16):
                report += chunk
            os.close(pipe)
            assert len(report) == 16, "the child got no reply"
            child_sent_ns = int.from_bytes(report[:8], "little")
            reply_us = int.from_bytes(report[8:], "little")
            time.sleep(0.2)
            stalls = [s for s in server.stalls() if s.deadline_ns >= sent_ns - 5_000_000]
            stats = server.stats()
            telemetry: list[int] = []
            while True:
                try:
                    data = sock.recv(4096)
                except TimeoutError:
                    break
                packet = decode(data, from_board=True)
                if isinstance(packet.message, Telemetry):
                    telemetry.append(packet.timestamp_us)
                if len(telemetry) > 180:
                    break
        finally:
            sock.close()
    assert stalls and max(s.late_ns for s in stalls) > 20_000_000, stalls
    # The reply carries the time it was handled, on the host's clock: not before it was sent
    # (in the stall), whatever the deadline of the step the loop was catching up with.
    assert child_sent_ns > stall_start and reply_us * 1000 >= child_sent_ns
    # Telemetry: the frames sampled by the steps that caught up are stamped with their own
    # deadlines, one period (2 ms) apart; only a resync (over 50 ms behind) leaves a jump.
    steps = [b - a for a, b in itertools.pairwise(telemetry)]
    jumps = [d for d in steps if d != 2000]
    assert len(telemetry) > 150 and len(jumps) <= stats.overruns, (jumps, stats.overruns)
    if not any(s.overrun for s in stalls):
        # No resync: the loop caught up, and the frames it sent then carry the stall's times.
        inside = [t for t in telemetry if stall_start < t * 1000 < stall_end - 5_000_000]
        assert inside, "no frame carries a deadline inside the stall"
