"""A request whose answer waits behind telemetry the host has not read yet (a loop that fell
behind on a loaded machine) is not timed out and re-sent while that backlog drains.

Real UDP on loopback against a scripted board that answers STOP with a burst of telemetry
before its ACK; the host's per-frame work (a subscriber taking 1 ms a frame, standing for a
loaded machine's flows) makes the burst take about 0.2 s to read, several times the tries.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator, Callable
from dataclasses import replace

import pytest

from drivers.client import BoardNetwork, ClientOptions, TelemetryFrame, stop_boards
from drivers.errors import BoardTimeout, DriverError
from drivers.messages import Ack, ErrorCode, Message, MsgType, Packet, Request
from tests.scripted_board import Responder, start_scripted_board
from tests.test_client import telemetry

#: Telemetry the board sends ahead of its ACK, and the host's time per frame [s].
BURST = 200
FRAME_COST_S = 0.001
#: Three tries of 30 ms: the whole burst takes over twice that to read.
TRIES = ClientOptions(request_timeout_s=0.03, retries=2, listen_heartbeat_s=10.0)


@pytest.fixture
async def network() -> AsyncIterator[BoardNetwork]:
    net = await BoardNetwork.open("127.0.0.1")
    yield net
    await net.close()


def flooding(answers: bool) -> tuple[list[int], Responder]:
    """A board that answers a STOP with ``BURST`` telemetry frames, then (if ``answers``) an
    ACK; the list counts the STOPs it got."""
    stops: list[int] = []

    def respond(packet: Packet) -> list[Message]:
        m = packet.message
        if isinstance(m, Request) and m.kind == MsgType.STOP:
            stops.append(m.request_id)
            ack = [Ack(m.request_id, m.kind, ErrorCode.OK, 255)] if answers else []
            return [telemetry(position=k) for k in range(BURST)] + ack
        return []

    return stops, respond


def slow_frames(frames: list[int]) -> Callable[[TelemetryFrame], None]:
    """A subscriber keeping each frame's position, 1 ms per frame."""

    def on_frame(frame: TelemetryFrame) -> None:
        frames.append(frame.telemetry.position)
        time.sleep(FRAME_COST_S)  # the loop's work per frame on a loaded machine

    return on_frame


@pytest.mark.parametrize("backlog_wait_s", [2.0, 0.0])
async def test_an_answer_queued_behind_telemetry_is_waited_for(
    network: BoardNetwork, backlog_wait_s: float
) -> None:
    stops, respond = flooding(answers=True)
    board = await start_scripted_board(respond)
    options = replace(TRIES, backlog_wait_s=backlog_wait_s)
    client = network.board("127.0.0.1", board.port, name="Hip", options=options)
    frames: list[int] = []
    client.subscribe(slow_frames(frames))
    if backlog_wait_s == 0:
        # The old behaviour: every try times out while the ACK waits unread in the socket.
        with pytest.raises(BoardTimeout, match="no answer after 3 tries of 30 ms"):
            await client.stop()
        return
    await client.stop()
    counters = client.counters()
    # The re-sends kept their schedule (a lost STOP is mended at once), and after the last
    # try the ACK was waited for behind the burst instead of given up on.
    assert counters.retries == 2 and counters.timeouts == 0, counters
    assert len(stops) == 4  # the two copies a STOP starts with, then one per retry
    assert frames[:BURST] == list(range(BURST)), frames[:5]


async def test_a_request_still_times_out_when_no_answer_comes(network: BoardNetwork) -> None:
    stops, respond = flooding(answers=False)
    board = await start_scripted_board(respond)
    options = replace(TRIES, backlog_wait_s=2.0)
    client = network.board("127.0.0.1", board.port, name="Hip", options=options)
    frames: list[int] = []
    client.subscribe(slow_frames(frames))
    with pytest.raises(BoardTimeout, match="no answer after 3 tries"):
        await client.stop()
    assert len(stops) == 4  # two copies, then one per retry
    assert client.counters().timeouts == 1


def test_backlog_wait_is_checked() -> None:
    with pytest.raises(DriverError, match=r"backlog_wait_s must be in \[0, 60\], got -1"):
        ClientOptions(backlog_wait_s=-1)


async def test_stop_boards_stops_every_board_at_once(network: BoardNetwork) -> None:
    order: list[str] = []  # which board each STOP reached, in arrival order

    def noting(name: str, respond: Responder) -> Responder:
        def noted(packet: Packet) -> list[Message]:
            if isinstance(packet.message, Request) and packet.message.kind == MsgType.STOP:
                order.append(name)
            return respond(packet)

        return noted

    silent = noting("Silent", flooding(answers=False)[1])
    answering = noting("Answering", flooding(answers=True)[1])
    boards = [await start_scripted_board(respond) for respond in (silent, answering)]
    options = replace(TRIES, backlog_wait_s=0.0)
    clients = [
        network.board("127.0.0.1", b.port, name=name, options=options)
        for b, name in zip(boards, ("Silent", "Answering"), strict=True)
    ]
    failed = await stop_boards(clients)
    assert list(failed) == ["Silent"] and isinstance(failed["Silent"], BoardTimeout), failed
    assert clients[1].counters().timeouts == 0
    # Both STOPs went out at once: the answering board had its STOP before the silent one's
    # re-sends (one after the other, it would have come after all four).
    assert order.count("Silent") == 4 and order.count("Answering") == 2, order
    assert order.index("Answering") < len(order) - order[::-1].index("Silent") - 1, order
