"""Shared by the console tests: a real emulator and a real console server on loopback.

Each test gets its own emulator (ephemeral UDP ports, flash in tmp_path) and its own
uvicorn on 127.0.0.1:0; both stop when the test ends. ``WsClient`` is the console's own
page client (every wait bounded, binary telemetry frames decoded and acked) with the session
of its welcome.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from console.boards import BoardEndpoint
from console.observer import emulator_truth
from console.page_client import PageClient
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from drivers.messages import Message, MsgType, Packet, Request
from drivers.protocol import decode, encode
from sim.link import LinkSpec, LossyLink
from sim.server import EmulatorServer, LoopStats

TOKEN = "test-token-0123456789"
#: The emulator kept real time over a window: no resync, and steps this close to their deadline.
MAX_LATE_US = 500.0


def real_time_kept(before: LoopStats, after: LoopStats) -> str | None:
    """None when the emulator kept real time between two snapshots of its loop, else how not.

    The emulated board stamps frames with the host's clock while its physics advances by a
    fixed step; a loop that falls behind (a loaded machine) stretches the frame period the
    observer sees, which no real board does. Power-balance figures of such a window say
    nothing about the observer.
    """
    steps = after.steps - before.steps
    late_sum = after.late_mean_us * after.steps - before.late_mean_us * before.steps
    late_us = late_sum / steps if steps > 0 else float("inf")
    resyncs = after.overruns - before.overruns
    if resyncs == 0 and late_us < MAX_LATE_US:
        return None
    return f"{resyncs} resyncs, steps {late_us:.0f} us late on average"


@contextmanager
def running_console(
    flash_dir: Path, scenario: str = "bench", **settings: Any
) -> Iterator[tuple[ConsoleServer, EmulatorServer]]:
    """The emulated boards of ``scenario`` (one bench board by default) and a console
    serving them, stopped on exit."""
    with EmulatorServer(scenario=scenario, host="127.0.0.1", port=0, flash_dir=flash_dir) as emu:
        endpoints = tuple(BoardEndpoint(host, port) for _, host, port in emu.endpoints)
        settings.setdefault("observer_truth", emulator_truth(emu))
        with ConsoleServer(ConsoleSettings(endpoints, TOKEN, **settings), port=0) as server:
            yield server, emu


@contextmanager
def linked_console(
    flash_dir: Path, **settings: Any
) -> Iterator[tuple[ConsoleServer, EmulatorServer, LossyLink]]:
    """As ``running_console``, with a (clean) lossy link between console and board, whose
    ``blackout`` silences the board."""
    with EmulatorServer(scenario="bench", host="127.0.0.1", port=0, flash_dir=flash_dir) as emu:
        boards = [(host, port) for _, host, port in emu.endpoints]
        with LossyLink(LinkSpec(), boards) as link:
            endpoints = tuple(BoardEndpoint(host, port) for host, port in link.endpoints)
            with ConsoleServer(ConsoleSettings(endpoints, TOKEN, **settings), port=0) as server:
                yield server, emu, link


class WsClient(PageClient):
    """A browser stand-in on the console's websocket (console/page_client.py), with the
    session the console's welcome gave it."""

    def __init__(self, server: ConsoleServer, token: str = TOKEN) -> None:
        super().__init__(f"ws://{server.host}:{server.port}/ws?token={token}", open_timeout=5)
        self.welcome = self.wait(lambda m: m["type"] == "welcome")
        self.session: str = self.welcome["session"]

    def board_state(
        self,
        predicate: Callable[[dict[str, Any]], bool],
        board: str = "Bench",
        timeout: float = 3.0,
    ) -> dict[str, Any]:
        """The first pushed telemetry of ``board`` whose state matches ``predicate``."""
        msg = self.wait(
            lambda m: (
                m["type"] == "telemetry"
                and m["boards"][board]["frame"] is not None
                and predicate(m["boards"][board])
            ),
            timeout,
        )
        state: dict[str, Any] = msg["boards"][board]
        return state


class RawHost:
    """Another host on the lab network: arms the board behind the console's back."""

    def __init__(self, emu: EmulatorServer) -> None:
        _, host, port = emu.endpoints[0]
        self.board = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.seq = 0

    def request(self, kind: MsgType) -> Message:
        """Send MOVE / STOP and return the board's ACK."""
        self.seq += 1
        self.sock.sendto(encode(Packet(0, self.seq, 0, Request(kind, self.seq))), self.board)
        while True:
            packet = decode(self.sock.recv(1024), from_board=True)
            if getattr(packet.message, "request_id", None) == self.seq:
                return packet.message

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
