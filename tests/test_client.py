"""The asyncio driver against a scripted board on loopback: retries, timeouts, counters."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator

import pytest

from drivers import protocol
from drivers.client import BoardClient, BoardNetwork, ClientOptions
from drivers.errors import BoardRefused, BoardTimeout
from drivers.messages import (
    CONFIG_LIMITS,
    Ack,
    BoardConfig,
    BoardInfo,
    Command,
    ConfigReport,
    ConfigRequest,
    ConfigWrite,
    ErrorCode,
    Heartbeat,
    InputMode,
    Message,
    MsgType,
    Packet,
    Request,
    Telemetry,
)
from tests.scripted_board import ScriptedBoard, start_scripted_board

FAST = ClientOptions(request_timeout_s=0.03, retries=2, listen_heartbeat_s=0.05)


def telemetry(position: int = 0, last_cmd_seq: int = 0) -> Telemetry:
    return Telemetry(
        position, 0, 0, 0, 0, 0, 25.0, 25600, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        last_cmd_seq, 0, 0,
    )  # fmt: skip


def obedient(packet: Packet) -> list[Message]:
    """A board that answers every request correctly."""
    m = packet.message
    if isinstance(m, ConfigRequest):
        return [ConfigReport(m.request_id, BoardConfig(pos_p_gain=4242))]
    if isinstance(m, ConfigWrite):
        code, field, _ = m.config.validate()
        index = [lim.name for lim in CONFIG_LIMITS].index(field) if field else 255
        return [Ack(m.request_id, MsgType.CONFIG_WRITE, code, index)]
    if isinstance(m, Request) and m.kind == MsgType.INFO_REQUEST:
        return [BoardInfo(m.request_id, "Hip", 1, 100_000)]
    if isinstance(m, Request):
        return [Ack(m.request_id, m.kind, ErrorCode.OK, 255)]
    return []


@pytest.fixture
async def network() -> AsyncIterator[BoardNetwork]:
    net = await BoardNetwork.open("127.0.0.1")
    yield net
    await net.close()


async def pair(network: BoardNetwork, respond=obedient) -> tuple[ScriptedBoard, BoardClient]:  # type: ignore[no-untyped-def]
    board = await start_scripted_board(respond)
    return board, network.board("127.0.0.1", board.port, name="Hip", options=FAST)


async def test_request_config_and_info_with_rtt(network: BoardNetwork) -> None:
    _, client = await pair(network)
    config = await client.request_config()
    info = await client.request_info()
    assert config.pos_p_gain == 4242 and client.config == config
    assert info.name == "Hip" and info.counts_per_rad == 100_000
    counters = client.counters()
    assert counters.requests == 2 and counters.retries == 0 and counters.rtt_us.count == 2
    assert 0 < counters.rtt_us.max < 30_000


async def test_lost_answers_are_retried_with_the_same_request_id(network: BoardNetwork) -> None:
    seen: list[int] = []

    def flaky(packet: Packet) -> list[Message]:
        if isinstance(packet.message, ConfigRequest):
            seen.append(packet.message.request_id)
            if len(seen) < 3:
                return []
        return obedient(packet)

    _, client = await pair(network, flaky)
    await client.request_config()
    assert len(seen) == 3 and len(set(seen)) == 1
    assert client.counters().retries == 2


async def test_silence_times_out_after_every_retry(network: BoardNetwork) -> None:
    board, client = await pair(network, lambda packet: [])
    with pytest.raises(BoardTimeout) as err:
        await client.move()
    assert "3 tries" in str(err.value)
    assert isinstance(err.value, asyncio.TimeoutError)
    moves = [p for p in board.received if isinstance(p.message, Request)]
    assert len(moves) == 3
    assert client.counters().timeouts == 1 and not client.holding


async def test_refused_write_raises_with_code_and_field(network: BoardNetwork) -> None:
    _, client = await pair(network)
    good = await client.request_config()
    with pytest.raises(BoardRefused) as err:
        await client.write_config(BoardConfig(bcast_period=0))
    assert err.value.code == ErrorCode.OUT_OF_RANGE and err.value.field == "bcast_period"
    assert client.config == good
    assert client.counters().refused == 1


async def test_stop_goes_out_twice_at_once(network: BoardNetwork) -> None:
    board, client = await pair(network)
    await client.stop()
    stops = [p for p in board.received if isinstance(p.message, Request)]
    assert len(stops) == 2 and stops[0].message == stops[1].message
    assert client.counters().unexpected <= 1  # the second copy's answer nobody waits for


async def test_telemetry_sequence_accounting_and_stream(network: BoardNetwork) -> None:
    board, client = await pair(network)
    client.heartbeat()  # lets the scripted board learn our address
    await asyncio.sleep(0.02)
    stream = client.frames()
    first = asyncio.ensure_future(anext(stream))
    for seq in (100, 101, 104, 104, 102, 105):
        board.send(telemetry(position=seq), seq=seq)
    frame = await asyncio.wait_for(first, 1)
    assert frame.seq == 100 and frame.board == "Hip"
    await asyncio.sleep(0.05)
    counters = client.counters()
    assert counters.frames == 4
    assert counters.duplicates == 1 and counters.reordered == 1
    assert counters.lost == 1  # 103 never came; 102 came late
    assert client.latest is not None and client.latest.telemetry.position == 105
    await stream.aclose()


async def test_malformed_datagrams_are_counted_and_harmless(network: BoardNetwork) -> None:
    board, client = await pair(network)
    client.heartbeat()
    await asyncio.sleep(0.02)
    good = protocol.encode(Packet(3, 1, 0, telemetry(position=7)))
    board.send_raw(b"garbage")
    board.send_raw(good[:-1] + bytes([good[-1] ^ 1]))
    board.send_raw(protocol.encode(Packet(3, 1, 0, Heartbeat())))  # host-only type
    board.send_raw(good)
    board.seq = 1
    await asyncio.sleep(0.05)
    counters = client.counters()
    reasons = dict(counters.malformed_by_reason)
    assert counters.malformed == 3
    assert reasons == {"too_short": 1, "bad_checksum": 1, "wrong_direction": 1}
    assert client.latest is not None and client.latest.telemetry.position == 7
    assert (await client.request_config()).pos_p_gain == 4242


async def test_heartbeats_speed_up_while_holding(network: BoardNetwork) -> None:
    board, client = await pair(network)
    client.config = BoardConfig(watchdog_ms=50)
    client.start()
    await asyncio.sleep(0.25)
    listening = sum(isinstance(p.message, Heartbeat) for p in board.received)
    await client.move()
    board.received.clear()
    await asyncio.sleep(0.25)
    holding = sum(isinstance(p.message, Heartbeat) for p in board.received)
    assert 2 <= listening <= 8  # every 50 ms
    assert holding >= 2 * listening  # every 10 ms (20 % of 50 ms)


async def test_commands_carry_increasing_seq_and_ack_via_telemetry(network: BoardNetwork) -> None:
    board, client = await pair(network)
    seqs = [client.command(InputMode.POSITION, position=i) for i in range(5)]
    await asyncio.sleep(0.05)
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    commands = [p for p in board.received if isinstance(p.message, Command)]
    assert [p.seq for p in commands] == seqs
    board.send(telemetry(last_cmd_seq=seqs[-1]))
    await asyncio.sleep(0.05)
    counters = client.counters()
    assert counters.last_command_seq == counters.last_command_applied == seqs[-1]


async def test_unknown_sources_are_counted_by_the_network(network: BoardNetwork) -> None:
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.sendto(b"hello", network.local_address)
        await asyncio.sleep(0.05)
    finally:
        stranger.close()
    assert network.unknown_source == 1


async def test_slow_consumer_skips_oldest_frames(network: BoardNetwork) -> None:
    board, client = await pair(network)
    client.options = ClientOptions(stream_queue=4)
    client.heartbeat()
    await asyncio.sleep(0.02)
    stream = client.frames()
    for seq in range(1, 21):
        board.send(telemetry(position=seq), seq=seq)
    await asyncio.sleep(0.05)
    kept = [await anext(stream) for _ in range(4)]
    assert [f.seq for f in kept] == [17, 18, 19, 20]
    assert client.counters().stream_drops == 16 and client.counters().frames == 20
    await stream.aclose()
