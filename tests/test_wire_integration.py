"""The real driver against the real emulator over UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from backend.child_process import ChildProcess
from console.cli import main as jimi
from drivers.client import BoardClient, BoardNetwork, ClientOptions, TelemetryFrame
from drivers.discovery import discover, port_range
from drivers.errors import BoardRefused
from drivers.messages import COUNTS_PER_RAD, ErrorCode, Fault, InputMode, MotorState
from sim.server import EmulatorServer


@pytest.fixture
def server(tmp_path: Path) -> Iterator[EmulatorServer]:
    with EmulatorServer("bench", host="127.0.0.1", port=0, flash_dir=tmp_path) as srv:
        yield srv


@pytest.fixture
async def client(server: EmulatorServer) -> AsyncIterator[BoardClient]:
    network = await BoardNetwork.open("127.0.0.1")
    name, host, port = server.endpoints[0]
    board = network.board(host, port, name=name, options=ClientOptions(request_timeout_s=0.2))
    board.start()
    await board.next_frame(2.0)
    yield board
    await network.close()


async def frame_where(client: BoardClient, ok, timeout_s: float = 3.0) -> TelemetryFrame:  # type: ignore[no-untyped-def]
    """The first frame satisfying ``ok``."""
    deadline = time.monotonic() + timeout_s
    async with client.frames() as stream:
        while time.monotonic() < deadline:
            frame = await asyncio.wait_for(anext(stream), timeout_s)
            if ok(frame.telemetry):
                return frame
    raise AssertionError(f"no frame matched within {timeout_s} s; last {client.latest}")


async def test_config_round_trip(client: BoardClient) -> None:
    config = await client.request_config()
    await client.write_config(replace(config, pos_p_gain=123_456, pos_d_gain=789))
    again = await client.request_config()
    assert (again.pos_p_gain, again.pos_d_gain) == (123_456, 789)
    assert again == replace(config, pos_p_gain=123_456, pos_d_gain=789)


async def test_refused_write_names_field_and_changes_nothing(client: BoardClient) -> None:
    before = await client.request_config()
    with pytest.raises(BoardRefused) as err:
        await client.write_config(replace(before, current_limit_ma=50_000, pos_p_gain=1))
    assert err.value.code == ErrorCode.OUT_OF_RANGE
    assert err.value.field == "current_limit_ma"
    assert await client.request_config() == before


async def test_position_command_moves_the_bench(client: BoardClient) -> None:
    # Not a watchdog test: leave room for a loaded machine's pauses.
    await client.write_config(replace(await client.request_config(), watchdog_ms=500))
    await client.move()
    start = await frame_where(client, lambda t: t.armed)
    target = start.telemetry.position + int(0.5 * 17 * COUNTS_PER_RAD)  # half a radian of link
    # Every frame from here on, in order: the link's first pass is read from these, not from
    # a stream opened later (a loaded machine opened it with the link already swinging back).
    seen: list[TelemetryFrame] = []
    unsubscribe = client.subscribe(seen.append)
    for _ in range(150):
        client.command(InputMode.POSITION, position=target)
        await asyncio.sleep(0.01)
    frame = await frame_where(
        client, lambda t: abs(t.position - target) < 0.05 * COUNTS_PER_RAD * 17
    )
    assert frame.telemetry.mode is InputMode.POSITION
    # The link follows through the soft spring, held back by the 2 kg pendulum's weight (it
    # lags the rotor, so it is waited for rather than read off the rotor's frame).
    moved = start.telemetry.twin_pos + 0.1 * COUNTS_PER_RAD
    await frame_where(client, lambda t: t.twin_pos > moved)
    unsubscribe()
    followed = next(f for f in seen if f.telemetry.twin_pos > moved)  # its first pass
    assert followed.telemetry.deflection > 0, followed
    last = client.counters().last_command_seq
    await frame_where(client, lambda t: t.last_cmd_seq == last)  # the board applied them all
    await client.stop()


async def test_watchdog_trips_within_two_timeouts_and_never_auto_resumes(
    client: BoardClient,
) -> None:
    config = await client.request_config()
    await client.write_config(replace(config, watchdog_ms=100))
    await client.move()
    held = client.command(InputMode.POSITION, position=client.latest.telemetry.position)  # type: ignore[union-attr]
    await asyncio.sleep(0.3)  # heartbeats keep it armed
    assert client.latest is not None and client.latest.telemetry.armed
    assert client.latest.telemetry.last_cmd_seq == held
    await client.close()  # the host goes quiet
    quiet_since = time.monotonic()
    tripped = await frame_where(client, lambda t: t.faults & Fault.WATCHDOG)
    elapsed = time.monotonic() - quiet_since
    assert elapsed < 2 * 0.100
    assert not tripped.telemetry.armed
    assert not tripped.telemetry.motor_state & MotorState.BRIDGE_ON
    # Heartbeats and commands come back: nothing moves until clear + MOVE.
    position = tripped.telemetry.position
    seqs = []
    for _ in range(20):
        client.heartbeat()
        seqs.append(client.command(InputMode.POSITION, position=position + 17 * COUNTS_PER_RAD))
        await asyncio.sleep(0.01)
    latest = client.latest
    assert latest is not None
    assert latest.telemetry.last_cmd_seq == held
    assert not latest.telemetry.armed
    assert abs(latest.telemetry.position - position) < 0.02 * 17 * COUNTS_PER_RAD
    await client.clear_faults()
    await client.move()
    applied = client.command(InputMode.POSITION, position=position)
    await frame_where(client, lambda t: t.last_cmd_seq == applied)


async def test_move_with_a_latched_fault_is_refused(client: BoardClient) -> None:
    await client.stop()
    await frame_where(client, lambda t: t.faults & Fault.EMERGENCY_STOP)
    with pytest.raises(BoardRefused) as err:
        await client.move()
    assert err.value.code == ErrorCode.FAULT_LATCHED
    await client.clear_faults()
    await client.move()
    await frame_where(client, lambda t: t.armed and not t.faults)


async def test_flash_survives_an_emulator_restart(tmp_path: Path) -> None:
    network = await BoardNetwork.open("127.0.0.1")
    try:
        with EmulatorServer("bench", port=0, flash_dir=tmp_path) as srv:
            name, host, port = srv.endpoints[0]
            board = network.board(host, port, name=name)
            saved = replace(await board.request_config(), pos_i_gain=4321, watchdog_ms=250)
            await board.write_config(saved)
            await board.save_flash()
        with EmulatorServer("bench", port=0, flash_dir=tmp_path) as srv:
            name, host, port = srv.endpoints[0]
            board = network.board(host, port, name=name)
            assert await board.request_config() == saved
    finally:
        await network.close()


async def test_discovery_names_the_boards(tmp_path: Path) -> None:
    with EmulatorServer("bench", port=0, count=3, flash_dir=tmp_path) as srv:
        network = await BoardNetwork.open("127.0.0.1")
        try:
            ports = [port for _, _, port in srv.endpoints]
            silent = max(ports) + 1000
            found = await discover(
                network, [("127.0.0.1", p) for p in [*ports, silent]], timeout_s=0.05
            )
            assert sorted(b.name for b in found) == ["Bench1", "Bench2", "Bench3"]
            assert {b.port for b in found} == set(ports)
            assert all(b.counts_per_rad == COUNTS_PER_RAD for b in found)
        finally:
            await network.close()
    assert port_range("127.0.0.1", 17000, 2) == [("127.0.0.1", 17000), ("127.0.0.1", 17001)]


def test_cli_emulate_announces_boards_and_probe_reads_them(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    proc = ChildProcess(
        [sys.executable, "-m", "console.cli", "emulate", "--port", "0", "--count", "2",
         "--flash-dir", str(tmp_path)],
        name="the emulator",
    )  # fmt: skip
    try:
        lines = [proc.ready(json.loads, 30.0) for _ in range(2)]
        assert [line["board"] for line in lines] == ["Bench1", "Bench2"]
        assert all(line["host"] == "127.0.0.1" and line["port"] > 0 for line in lines)
        endpoint = f"{lines[1]['host']}:{lines[1]['port']}"
        assert jimi(["probe", endpoint, "--seconds", "0.5", "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["board"] == "Bench2"
        assert set(report) >= {"config", "telemetry_hz", "counters", "last_frame"}
        assert report["config"]["bcast_period"] == 2
        assert 500 < report["telemetry_hz"] < 1500  # 1 kHz by default
        assert report["counters"]["malformed"] == 0
        assert report["last_frame"]["telemetry"]["mode_name"] == "IDLE"
    finally:
        assert proc.end() == 0  # a clean exit on SIGTERM


def test_cli_refuses_bad_arguments_clearly(capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(["probe", "nonsense", "--seconds", "0.1"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert jimi(["probe", "127.0.0.1:99999"]) == 2
    assert "1..65535" in capsys.readouterr().err
