"""Heartbeat loss: every board disarms within timeout + one heartbeat period of the last packet
that fed its watchdog, measured on the board's side (its own clock and its own record of that
packet); fed at 0.7 of the timeout it never trips.

The 100 trials run concurrently on ten emulated benches (500 Hz ticks, so the watchdog is
checked every 2 ms), all over real UDP: 60 under a full blackout of the lossy link (six
rounds of ten, 500 ms timeout), 30 with a console process killed by SIGKILL while it holds
the boards (three rounds of ten), 10 with the controlling browser tab (headless Chromium)
closed (two rounds of five). The console cases use a 1 s timeout: a console's heartbeats
share its event loop with everything it serves and stretch on a busy machine.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from console.page_client import PageClient
from drivers.client import BoardClient, BoardNetwork, ClientOptions
from drivers.messages import BoardConfig, Fault, Heartbeat, Packet
from drivers.protocol import encode
from sim.firmware import Firmware
from sim.link import LinkSpec, LossyLink
from sim.server import EmulatorServer
from tests.browser import launch, needs_chromium

BOARDS = 10
#: The watchdog timeout when this test's own driver holds the boards (long enough that the
#: driver's heartbeats, a tenth of it, survive this process sharing a busy machine).
TIMEOUT_MS = 500
#: ... and when a console process does: its heartbeats share an event loop with everything
#: else it serves, and stretch on a busy machine (a console finding, not under test here).
CONSOLE_TIMEOUT_MS = 1000
#: The driver's holding heartbeat, as a fraction of the watchdog timeout.
HEARTBEAT_FRACTION = ClientOptions().hold_heartbeat_fraction
TOKEN = "hardening-token-0123456789"


@dataclass(frozen=True)
class Trip:
    """One board's watchdog trip as the board saw it."""

    board: str
    after_last_feed_ms: float
    """Board clock: trip time minus the time of the last datagram that fed the watchdog."""


@pytest.fixture
def benches(tmp_path: Path) -> Iterator[EmulatorServer]:
    """Ten benches at 500 Hz physics (the watchdog is checked every tick, 2 ms): light enough to
    keep real time on a busy machine."""
    with EmulatorServer(
        "bench", port=0, count=BOARDS, physics_hz=500, flash_dir=tmp_path / "flash"
    ) as server:
        yield server


def _set_timeout(server: EmulatorServer, timeout_ms: int) -> None:
    """Every board's watchdog timeout, straight into the firmware before anyone arms;
    telemetry at 100 Hz, so that ten boards do not load a console that is not under test."""
    for name, *_ in server.endpoints:
        fw = server.firmware(name)
        fw.config = replace(fw.config, watchdog_ms=timeout_ms, bcast_period=20)


def _wait(predicate: object, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def _trips(firmwares: list[Firmware], timeout_s: float = 2.0) -> list[Trip]:
    """Wait until every board disarmed, and read when and why on the board's side."""
    _wait(lambda: not any(fw.armed for fw in firmwares), timeout_s, "every board to disarm")
    trips = []
    for fw in firmwares:
        assert fw.faults & Fault.WATCHDOG, f"{fw.name} disarmed without a watchdog trip"
        trips.append(Trip(fw.name, (fw.watchdog_trip_ns - fw.last_feed_ns) / 1e6))
    return trips


def _check_bounds(trips: list[Trip], timeout_ms: int) -> None:
    period_ms = HEARTBEAT_FRACTION * timeout_ms
    for trip in trips:
        # Never early (that would be a false trip), never later than one heartbeat period late.
        assert timeout_ms < trip.after_last_feed_ms <= timeout_ms + period_ms, trip


async def _arm_all(clients: list[BoardClient]) -> None:
    for client in clients:
        await client.clear_faults()
        await client.move()


async def test_blackout_disarms_every_board_in_time(benches: EmulatorServer) -> None:
    _set_timeout(benches, TIMEOUT_MS)
    firmwares = [benches.firmware(name) for name, *_ in benches.endpoints]
    trips: list[Trip] = []
    with LossyLink(LinkSpec(), [(h, p) for _, h, p in benches.endpoints]) as link:
        async with await BoardNetwork.open("127.0.0.1") as network:
            clients = []
            for (name, *_), (host, port) in zip(benches.endpoints, link.endpoints, strict=True):
                client = network.board(host, port, name=name)
                client.start()
                await client.request_config()
                clients.append(client)
            for _ in range(6):
                link.blackout(False)
                await _arm_all(clients)
                await asyncio.sleep(2 * TIMEOUT_MS / 1000)  # held: heartbeats get through
                assert all(fw.armed for fw in firmwares), (
                    [(fw.name, fw.faults) for fw in firmwares],
                    benches.stats(),
                )
                link.blackout(True)
                trips += await asyncio.to_thread(_trips, firmwares)
            link.blackout(False)
    assert len(trips) == 60
    _check_bounds(trips, TIMEOUT_MS)


_CHILD = """
import sys, time
from console.boards import BoardEndpoint
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
endpoints = tuple(BoardEndpoint("127.0.0.1", int(p)) for p in sys.argv[2:])
with ConsoleServer(ConsoleSettings(endpoints, sys.argv[1]), port=0) as server:
    print(server.port, flush=True)
    time.sleep(600)
"""


def _operate(port: int, names: list[str]) -> PageClient:
    """Take control of a console on ``port`` and MOVE every board, over its websocket (left
    open: an operator who leaves releases the boards)."""
    # Requests only: no binary telemetry frames among the replies.
    page = PageClient(f"ws://127.0.0.1:{port}/ws?token={TOKEN}&telemetry=off")
    requests: list[tuple[str, dict[str, str]]] = [("take_control", {})]
    for name in names:
        requests += [("clear_faults", {"board": name}), ("move", {"board": name})]
    for kind, fields in requests:
        reply = page.request(kind, 5.0, **fields)
        assert reply["ok"], json.dumps(reply)
    return page


@contextmanager
def console_process(
    server: EmulatorServer, boards: slice = slice(None)
) -> Iterator[tuple[subprocess.Popen[str], int]]:
    """A console in a process of its own on (some of) the benches of ``server``:
    (process, HTTP port)."""
    ports = [str(p) for _, _, p in server.endpoints[boards]]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, TOKEN, *ports], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout is not None
        yield child, int(child.stdout.readline())
    finally:
        child.kill()
        child.wait(10)


def test_killed_console_disarms_every_board_in_time(benches: EmulatorServer) -> None:
    _set_timeout(benches, CONSOLE_TIMEOUT_MS)
    firmwares = [benches.firmware(name) for name, *_ in benches.endpoints]
    trips: list[Trip] = []
    for _ in range(3):
        with console_process(benches) as (child, port):
            ws = _operate(port, [name for name, *_ in benches.endpoints])
            try:
                time.sleep(CONSOLE_TIMEOUT_MS / 1000)
                assert all(fw.armed for fw in firmwares), (
                    "a board tripped while the console held it"
                )
                child.send_signal(signal.SIGKILL)
                trips += _trips(firmwares)
            finally:
                ws.close()
    assert len(trips) == 30
    _check_bounds(trips, CONSOLE_TIMEOUT_MS)


async def _tab_round(port: int, firmwares: list[Firmware]) -> list[Trip]:
    """Open the page, take control, MOVE every board, close the tab: the boards' trips."""
    from playwright.async_api import async_playwright, expect

    async with async_playwright() as pw:
        chromium = await launch(pw)
        try:
            page = await chromium.new_page(viewport={"width": 1500, "height": 1000})
            await page.goto(f"http://127.0.0.1:{port}/?token={TOKEN}")
            await expect(page.locator("#link-state")).to_have_text("live", timeout=10_000)
            await page.click("#take-control")
            for fw in firmwares:
                move = page.locator(f"#board-{fw.name} button.move")
                await expect(move).to_be_enabled(timeout=10_000)
                await move.click()
                status = page.locator(f"#board-{fw.name} .status")
                await expect(status).to_have_text("MOVE: ok", timeout=10_000)
            await asyncio.sleep(CONSOLE_TIMEOUT_MS / 1000)
            assert all(fw.armed for fw in firmwares), "a board tripped while the tab held it"
            await page.close()  # the controlling tab goes away
            return await asyncio.to_thread(_trips, firmwares, 5.0)
        finally:
            await chromium.close()


@needs_chromium
async def test_closed_tab_disarms_every_board_in_time(benches: EmulatorServer) -> None:
    _set_timeout(benches, CONSOLE_TIMEOUT_MS)
    firmwares = [benches.firmware(name) for name, *_ in benches.endpoints]
    trips: list[Trip] = []
    # Two rounds of five boards: a page of ten panels loads the console enough to stretch its
    # heartbeats past the timeout on a busy machine (a console finding, not under test here).
    for boards in (slice(0, 5), slice(5, 10)):
        # The console in its own process, as in the lab: not sharing this interpreter.
        with console_process(benches, boards) as (_child, port):
            trips += await _tab_round(port, firmwares[boards])
    assert len(trips) == 10
    _check_bounds(trips, CONSOLE_TIMEOUT_MS)


@pytest.mark.timeout(200)
def test_fed_at_seven_tenths_of_the_timeout_never_trips(benches: EmulatorServer) -> None:
    # A long timeout, so that the feeding host's own scheduling on a busy machine stays far
    # inside it; the feed is still exactly 0.7 of it.
    timeout_ms = 1000
    for name, *_ in benches.endpoints:
        fw = benches.firmware(name)
        fw.config = replace(BoardConfig(), watchdog_ms=timeout_ms)
    firmwares = [benches.firmware(name) for name, *_ in benches.endpoints]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    seq = 0

    def send_all(message: object) -> None:
        nonlocal seq
        for _, host, port in benches.endpoints:
            seq += 1
            sock.sendto(encode(Packet(0, seq, 0, message)), (host, port))  # type: ignore[arg-type]

    from drivers.messages import MsgType, Request

    try:
        send_all(Request(MsgType.MOVE, 1))
        _wait(lambda: all(fw.armed for fw in firmwares), 2.0, "every board armed")
        period_s = 0.7 * timeout_ms / 1000
        start = time.monotonic()
        next_at = start + period_s
        gaps, last = [], start
        while time.monotonic() - start < 120.0:
            time.sleep(max(0.0, next_at - time.monotonic()))
            send_all(Heartbeat(hold=True))
            now = time.monotonic()
            gaps.append(now - last)
            last, next_at = now, next_at + period_s
            assert all(fw.armed for fw in firmwares), f"tripped after {now - start:.1f} s"
        # The premise held: no gap of the feed itself reached the timeout.
        assert max(gaps) < timeout_ms / 1000, max(gaps)
        assert len(gaps) >= 120.0 / period_s - 2
        assert not any(fw.faults & Fault.WATCHDOG for fw in firmwares)
    finally:
        sock.close()
