"""STOP ahead of a full queue: the STOP-only port, through the real driver and emulator on UDP."""

from __future__ import annotations

import asyncio
import socket
from dataclasses import replace
from pathlib import Path

import pytest

from bench.stop import run_stop_bench
from drivers.client import BoardNetwork
from drivers.messages import Fault, InputMode, MsgType, Packet, Request
from drivers.protocol import encode
from sim.server import EmulatorServer


def test_every_trial_stops_with_10000_setpoints_queued() -> None:
    # The timing is the benchmark's business (`jimi bench stop`); here every trial must stop.
    result = run_stop_bench(boards=2, trials=10, queued=10_000, rate_hz=1000.0)
    assert result["trials"] == 10
    assert result["stopped_trials"] == 10
    assert result["main_port_stopped_trials"] == result["main_port_trials"] == 2
    for key in ("stop_latency_ms", "board_stop_ms", "main_port_stop_latency_ms"):
        assert set(result[key]) == {"p50", "p99", "max"}
        assert 0 < result[key]["p50"] <= result[key]["p99"]


async def test_driver_stop_goes_through_the_stop_port_under_a_flood(tmp_path: Path) -> None:
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        (_, host, port), (_, _, stop_port) = server.endpoints[0], server.stop_endpoints[0]
        firmware = server.firmware("Bench")
        async with await BoardNetwork.open("127.0.0.1") as network:
            client = network.board(host, port, name="Bench", stop_port=stop_port)
            client.start()
            config = await client.request_config()
            await client.write_config(replace(config, watchdog_ms=2000))
            await client.move()
            position = (await client.next_frame()).telemetry.position
            for _ in range(10_000):
                client.command(InputMode.POSITION, position=position)
            await client.stop()
            assert not firmware.armed
            assert firmware.faults & Fault.EMERGENCY_STOP
            assert server.stats().stop_port_stops >= 1


async def test_only_stop_is_accepted_on_the_stop_port(tmp_path: Path) -> None:
    with EmulatorServer("bench", port=0, flash_dir=tmp_path) as server:
        (_, host, port), (_, _, stop_port) = server.endpoints[0], server.stop_endpoints[0]
        firmware = server.firmware("Bench")
        async with await BoardNetwork.open("127.0.0.1") as network:
            client = network.board(host, port, name="Bench")
            client.start()
            await client.move()
            before = firmware.counters()
            # A MOVE, a CLEAR_FAULTS and garbage on the STOP port: dropped, nothing changes.
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                for seq, kind in enumerate((MsgType.MOVE, MsgType.CLEAR_FAULTS), start=1):
                    packet = Packet(0, seq, 0, Request(kind, seq))
                    raw.sendto(encode(packet), (host, stop_port))
                raw.sendto(b"\x00" * 40, (host, stop_port))
                for _ in range(100):
                    if server.stats().stop_port_refused >= 3:
                        break
                    await asyncio.sleep(0.01)
            finally:
                raw.close()
            assert server.stats().stop_port_refused == 3
            assert server.stats().stop_port_stops == 0
            assert firmware.armed and firmware.holder == network.local_address
            # Never even decoded: the board counts no malformed datagram and latches nothing.
            assert firmware.counters().rx_malformed == before.rx_malformed
            assert firmware.faults == 0


def test_fixed_ports_put_the_stop_port_at_an_offset(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
    if base + 1001 > 65535:
        pytest.skip("the ephemeral port is too high for a fixed offset")
    server = EmulatorServer("bench", port=base, flash_dir=tmp_path, count=2)
    try:
        assert [p for _, _, p in server.endpoints] == [base, base + 1]
        assert [p for _, _, p in server.stop_endpoints] == [base + 1000, base + 1001]
    finally:
        server.stop()
