"""A scripted board on a loopback socket, for driver behaviours the emulator never shows.

Tests of the real firmware go through ``sim.server``; this peer exists to drop, repeat and
corrupt answers on purpose (a lossy or buggy board), which real firmware does not do on cue.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers import protocol
from drivers.errors import ProtocolError
from drivers.messages import Message, Packet

Address = tuple[str, int]
Responder = Callable[[Packet], list[Message]]


@dataclass
class ScriptedBoard(asyncio.DatagramProtocol):
    """Answers each valid host datagram with what ``respond`` returns."""

    respond: Responder
    board_id: int = 3
    received: list[Packet] = field(default_factory=list)
    malformed: int = 0
    seq: int = 0
    transport: asyncio.DatagramTransport | None = None
    host: Address | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        self.host = (str(addr[0]), int(str(addr[1])))
        try:
            packet = protocol.decode(data, from_board=False)
        except ProtocolError:
            self.malformed += 1
            return
        self.received.append(packet)
        for message in self.respond(packet):
            self.send(message)

    def send(self, message: Message, seq: int | None = None) -> None:
        """Send a message to the last host heard from."""
        assert self.transport is not None and self.host is not None
        # One counter for every datagram to the host, as a board keeps per subscriber.
        self.seq = self.seq + 1 if seq is None else seq
        seq = self.seq
        self.send_raw(protocol.encode(Packet(self.board_id, seq, 0, message)))

    def send_raw(self, data: bytes) -> None:
        """Send bytes to the last host heard from."""
        assert self.transport is not None and self.host is not None
        self.transport.sendto(data, self.host)

    @property
    def port(self) -> int:
        """The bound port."""
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])


async def start_scripted_board(respond: Responder) -> ScriptedBoard:
    """Bind a scripted board on 127.0.0.1 with an ephemeral port."""
    loop = asyncio.get_running_loop()
    board = ScriptedBoard(respond)
    await loop.create_datagram_endpoint(lambda: board, local_addr=("127.0.0.1", 0))
    return board
