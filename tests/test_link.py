"""The lossy-link proxy between the real driver and the real emulator, on loopback."""

from __future__ import annotations

import asyncio
import json
import select
import socket
import sys
import threading
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from backend.child_process import ChildProcess
from drivers.client import BoardClient, BoardNetwork, ClientOptions
from drivers.messages import Fault, MsgType
from sim.link import LinkSpec, LinkSpecError, LossyLink
from sim.server import EmulatorServer


def test_spec_parses_every_item() -> None:
    spec = LinkSpec.parse("loss=5%,delay=20ms±10ms,dup=1%,reorder=1%,corrupt=0.5%,seed=7")
    assert spec == LinkSpec(
        loss=0.05, delay_s=0.02, jitter_s=0.01, dup=0.01, reorder=0.01, corrupt=0.005, seed=7
    )
    assert LinkSpec.parse("delay=500us+-100us").jitter_s == pytest.approx(1e-4)
    blackout = LinkSpec.parse("blackout=1s+250ms")
    assert (blackout.blackout_at_s, blackout.blackout_s) == (1.0, 0.25)
    assert LinkSpec.parse("") == LinkSpec()


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("loss=5", "percentage"),
        ("loss=150%", "percentage"),
        ("delay=fast", "duration"),
        ("jam=1%", "allowed: loss"),
        ("loss=1%,loss=2%", "twice"),
        ("blackout=2s", "START+LENGTH"),
        ("seed=x", "whole number"),
        ("nonsense", "NAME=VALUE"),
    ],
)
def test_bad_specs_say_what_is_allowed(text: str, says: str) -> None:
    with pytest.raises(LinkSpecError) as err:
        LinkSpec.parse(text)
    assert says in str(err.value)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[EmulatorServer]:
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as srv:
        yield srv


async def _client(link: LossyLink, name: str = "Bench") -> tuple[BoardNetwork, BoardClient]:
    network = await BoardNetwork.open("127.0.0.1")
    host, port = link.endpoints[0]
    client = network.board(host, port, name=name, options=ClientOptions(request_timeout_s=0.1))
    client.start()
    return network, client


@pytest.fixture
async def impaired(server: EmulatorServer) -> AsyncIterator[tuple[LossyLink, BoardClient]]:
    spec = LinkSpec(loss=0.05, dup=0.05, reorder=0.05, corrupt=0.02, seed=11)
    with LossyLink(spec, [(h, p) for _, h, p in server.endpoints]) as link:
        network, client = await _client(link)
        try:
            yield link, client
        finally:
            await network.close()


async def test_driver_counts_what_the_link_did(impaired: tuple[LossyLink, BoardClient]) -> None:
    link, client = impaired
    await client.next_frame(2.0)
    # Over 800 frames through the link (1 s at 1 kHz; a loaded machine's emulator sends
    # fewer per second, so they are waited for rather than a fixed second).
    down = link.to_host
    since = time.monotonic()
    while down.received <= 800 and time.monotonic() - since < 20.0:
        await asyncio.sleep(0.05)
    counters = client.counters()
    assert down.received > 800
    assert counters.malformed == down.corrupted > 0
    assert counters.duplicates > 0 and counters.reordered > 0
    # Every frame the link dropped shows up as lost; a late one is not counted lost.
    assert abs(counters.lost - down.dropped) <= down.reordered + 2
    # Requests still get through, by retry where needed.
    config = await client.request_config()
    await client.write_config(replace(config, pos_p_gain=54_321))
    assert (await client.request_config()).pos_p_gain == 54_321


async def test_delay_shows_in_round_trip_time(server: EmulatorServer) -> None:
    spec = LinkSpec(delay_s=0.02, jitter_s=0.002)
    with LossyLink(spec, [(h, p) for _, h, p in server.endpoints]) as link:
        network, client = await _client(link)
        try:
            for _ in range(5):
                await client.request_info()
            rtt = client.counters().rtt_us
            assert 2 * 18_000 <= rtt.p50 <= 2 * 22_000 + 20_000
        finally:
            await network.close()


async def test_blackout_trips_the_watchdog(server: EmulatorServer) -> None:
    with LossyLink(LinkSpec(), [(h, p) for _, h, p in server.endpoints]) as link:
        network, client = await _client(link)
        try:
            await client.next_frame(2.0)
            await client.move()
            await asyncio.sleep(0.2)
            firmware = server.firmware("Bench")
            assert firmware.armed
            link.blackout(True)
            since = time.monotonic()
            while firmware.armed and time.monotonic() - since < 1.0:
                await asyncio.sleep(0.005)
            assert not firmware.armed and firmware.faults & Fault.WATCHDOG
            assert time.monotonic() - since < 2 * 0.1
            link.blackout(False)
            await client.clear_faults()
            await client.move()
            assert firmware.armed
        finally:
            await network.close()


def test_cli_emulate_with_a_link_announces_the_link_ports(tmp_path: Path) -> None:
    proc = ChildProcess(
        [sys.executable, "-m", "console.cli", "emulate", "--port", "0",
         "--flash-dir", str(tmp_path), "--link", "loss=1%,delay=1ms"],
        name="the emulator",
    )  # fmt: skip
    try:
        line = proc.ready(json.loads, 30.0)
        assert line["board"] == "Bench" and line["link"] == "loss=1%,delay=1ms"
        assert line["port"] != line["board_port"]
    finally:
        assert proc.end() == 0  # a clean exit on SIGTERM


class _AckEater:
    """A relay that forwards everything but the first ACK from the board (a lost MOVE ACK)."""

    def __init__(self, board: tuple[str, int]) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind(("127.0.0.1", 0))
        self.board = board
        self.eaten = 0
        self._host: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ack = int(MsgType.ACK)
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.up], [], [], 0.05)
            for sock in readable:
                data, addr = sock.recvfrom(4096)
                if sock is self.front:
                    self._host = addr
                    self.up.sendto(data, self.board)
                elif self._host is not None:
                    if data[3] == ack and not self.eaten:
                        self.eaten += 1
                        continue
                    self.front.sendto(data, self._host)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.front.close()
        self.up.close()


async def test_a_lost_move_ack_does_not_starve_the_watchdog(server: EmulatorServer) -> None:
    # The re-sent MOVE comes a request timeout after the first, here longer than the
    # watchdog: the driver must feed the board that armed meanwhile, or it trips and the
    # re-sent MOVE finds Watchdog latched.
    _, host, port = server.endpoints[0]
    fw = server.firmware("Bench")
    relay = _AckEater((host, port))
    try:
        async with await BoardNetwork.open("127.0.0.1") as network:
            options = ClientOptions(request_timeout_s=0.3)
            client = network.board(*relay.front.getsockname(), name="Bench", options=options)
            client.start()
            await client.next_frame(2.0)
            client.config = await client.request_config()
            assert client.config.watchdog_ms == 100
            trips = fw.watchdog_trip_ns
            await client.move()
            await asyncio.sleep(0.3)
            assert relay.eaten == 1
            assert client.counters().retries >= 1
            assert fw.armed and fw.watchdog_trip_ns == trips, hex(fw.faults)
            await client.stop()
    finally:
        relay.close()
