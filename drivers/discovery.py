"""Finding boards: ask candidate addresses who they are and keep those that answer."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from drivers.client import BoardNetwork, ClientOptions
from drivers.errors import DriverError


@dataclass(frozen=True, slots=True)
class DiscoveredBoard:
    """A board that answered INFO_REQUEST."""

    host: str
    port: int
    name: str
    firmware_version: int
    counts_per_rad: int


async def discover(
    network: BoardNetwork,
    candidates: list[tuple[str, int]],
    *,
    timeout_s: float = 0.2,
    retries: int = 1,
) -> list[DiscoveredBoard]:
    """Ask every candidate HOST:PORT for its identity in parallel; silent ones are skipped.

    Clients for boards that answered stay on the network, renamed after the board.
    """
    options = ClientOptions(request_timeout_s=timeout_s, retries=retries)

    async def ask(host: str, port: int) -> DiscoveredBoard | None:
        client = network.board(host, port, options=options)
        try:
            info = await client.request_info()
        except DriverError:
            return None
        client.name = info.name
        return DiscoveredBoard(
            client.address[0], port, info.name, info.firmware_version, info.counts_per_rad
        )

    found = await asyncio.gather(*(ask(host, port) for host, port in candidates))
    return [board for board in found if board is not None]


def port_range(host: str, first_port: int, count: int) -> list[tuple[str, int]]:
    """Candidates host:first_port .. host:first_port+count-1 (the emulator's layout)."""
    if not 1 <= count <= 256:
        raise DriverError(f"count must be in 1..256, got {count}")
    if not (first_port > 0 and first_port + count - 1 < 65536):
        raise DriverError(f"ports {first_port}..{first_port + count - 1} are not all valid")
    return [(host, first_port + i) for i in range(count)]
