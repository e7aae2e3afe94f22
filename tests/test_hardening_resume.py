"""No auto-resume: after a watchdog timeout or a STOP, returning heartbeats and commands cause
zero motion until the operator clears the fault and presses MOVE again (real UDP, real plant).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.messages import (
    Ack,
    Command,
    ErrorCode,
    Fault,
    Heartbeat,
    InputMode,
    Message,
    MsgType,
    Packet,
    Request,
)
from drivers.protocol import decode, encode
from sim.firmware import Firmware
from sim.server import EmulatorServer


class Host:
    """A host on UDP that numbers its own datagrams (so a test can send a stale one)."""

    def __init__(self, board: tuple[str, int]) -> None:
        self.board = board
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.seq = 0

    def send(self, message: Message, seq: int | None = None) -> int:
        """Send one datagram (with the next seq unless one is given); its seq."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        self.sock.sendto(encode(Packet(0, seq, 0, message)), self.board)
        return seq

    def request(self, kind: MsgType) -> Ack:
        """Send a request and return its ACK (telemetry in between is skipped)."""
        # Empty the socket first: telemetry piled up while we only sent would fill its buffer
        # and the kernel would drop the ACK on arrival.
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(2048)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(1.0)
        rid = self.seq + 1
        self.send(Request(kind, rid))
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            message = decode(self.sock.recv(1024), from_board=True).message
            if isinstance(message, Ack) and message.request_id == rid:
                return message
        raise AssertionError(f"no ACK for {kind.name}")

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[tuple[EmulatorServer, Host]]:
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        _, host, port = server.endpoints[0]
        client = Host((host, port))
        try:
            yield server, client
        finally:
            client.close()


def _returning_traffic(host: Host, fw: Firmware, seconds: float) -> None:
    """Holding heartbeats and commands far from the rotor, as a host that comes back would
    send; the board must not move for any of it."""
    target = fw.loop.position + 500_000  # 5 rad of rotor: plainly visible motion
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        host.send(Heartbeat(hold=True))
        host.send(Command(int(InputMode.POSITION), target, 0.0, 0))
        time.sleep(0.01)


def _assert_still(fw: Firmware, applied: int, position: int) -> None:
    assert not fw.armed and not fw.bridge_on
    assert fw.counters().commands_applied == applied
    # Disarmed, the rotor is free: it may settle by a hair, never follow the 5 rad target.
    assert abs(fw.loop.position - position) < 2_000


@pytest.mark.parametrize("how", ["timeout", "stop"])
def test_nothing_moves_until_clear_and_move(bench: tuple[EmulatorServer, Host], how: str) -> None:
    server, host = bench
    fw = server.firmware("Bench")
    assert host.request(MsgType.MOVE).status == ErrorCode.OK
    host.send(Command(int(InputMode.POSITION), fw.loop.position, 0.0, 0))
    early = host.seq + 1000  # a command that will arrive late, sent "before" the next MOVE
    if how == "stop":
        assert host.request(MsgType.STOP).status == ErrorCode.OK
        fault = Fault.EMERGENCY_STOP
    else:
        time.sleep(0.3)  # silent for 3 x the 100 ms watchdog
        fault = Fault.WATCHDOG
    assert fw.faults & fault and not fw.armed
    applied, position = fw.counters().commands_applied, fw.loop.position

    # The host comes back: heartbeats and commands, for half a second. Nothing moves.
    _returning_traffic(host, fw, 0.5)
    _assert_still(fw, applied, position)
    assert fw.counters().rx_ignored > 0

    # Clearing is not arming: still nothing moves.
    assert host.request(MsgType.CLEAR_FAULTS).status == ErrorCode.OK
    assert fw.faults == 0
    _returning_traffic(host, fw, 0.3)
    _assert_still(fw, applied, position)

    # MOVE re-arms at the present position; a command older than the MOVE stays dead.
    host.seq = early
    assert host.request(MsgType.MOVE).status == ErrorCode.OK
    stale = fw.counters().rx_stale
    host.send(Command(int(InputMode.POSITION), position + 500_000, 0.0, 0), seq=early - 1)
    time.sleep(0.05)
    assert fw.counters().rx_stale == stale + 1
    assert fw.counters().commands_applied == applied
    assert fw.armed and abs(fw.req_target - fw.loop.position) < 2_000
    # Only now does a fresh command apply.
    host.send(Command(int(InputMode.POSITION), position + 1_000, 0.0, 0))
    time.sleep(0.05)
    assert fw.counters().commands_applied == applied + 1
    assert fw.req_target == position + 1_000
    host.request(MsgType.STOP)
