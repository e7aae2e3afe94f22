"""The binary telemetry frames of ``/ws``: packing, decoding against the emulator's own
datagrams, and a browser that reads slowly (latest wins, skips counted, nothing piles up)."""

from __future__ import annotations

import json
import re
import socket
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from console.errors import MessageError
from console.serve import ConsoleServer
from console.telemetry_wire import (
    KINDS,
    WINDOW,
    Packer,
    ack_bytes,
    decode_frame,
    parse_ack,
)
from drivers.messages import Fault, Heartbeat, Packet, Telemetry
from drivers.protocol import decode, encode
from sim.server import EmulatorServer
from tests.browser import launch, needs_chromium
from tests.console_harness import TOKEN, WsClient, running_console


def test_a_packed_message_decodes_to_the_same_json() -> None:
    message: dict[str, Any] = {
        "type": "telemetry",
        "boards": {
            "Hip": {
                "frame": {"seq": 7, "values": {"position": -859642, "temp_c": 31.25}, "faults": []},
                "armed": True,
                "holding": False,
                "age_ms": None,
                "mode": "POSITION",
                "state": ["ARMED", "LIMITED"],
                "observer": {"estimate": None, "power": {}},
            },
            "Knee": {"frame": None, "big_us": 2**52 + 1},
        },
        "flows": [{"name": "a", "rate_hz": 2.5, "last_error": "boom"}, {"name": "b"}],
    }
    packer = Packer("telemetry")
    first = packer.pack(message)
    layout = json.loads(first.layout_text)
    assert layout["type"] == "layout" and layout["kind"] == "telemetry"
    frame = decode_frame(first.frame(1, 0), {"telemetry": layout})
    assert frame.message == message and (frame.seq, frame.skipped) == (1, 0)
    # Texts are the strings, string lists and empty objects; the rest is one float64 each.
    assert layout["texts"] == [
        ["boards", "Hip", "frame", "faults"], ["boards", "Hip", "mode"],
        ["boards", "Hip", "state"], ["boards", "Hip", "observer", "power"],
        ["flows", 0, "name"], ["flows", 0, "last_error"], ["flows", 1, "name"],
    ]  # fmt: skip
    assert first.count == len(layout["numbers"]) == 10 and layout["codes"] == "iifbbfffif"
    values = frame.message["boards"]["Hip"]["frame"]["values"]
    assert type(values["position"]) is int and type(values["temp_c"]) is float
    # Same shape, new values: same layout; a new shape: a new layout id.
    message["boards"]["Hip"]["frame"]["seq"] = 8
    assert packer.pack(message).layout is first.layout
    message["boards"]["Knee"]["frame"] = {"seq": 1}
    changed = packer.pack(message)
    assert changed.layout.layout_id == first.layout.layout_id + 1
    with pytest.raises(ValueError, match="before its layout message"):
        decode_frame(changed.frame(2, 0), {"telemetry": layout})
    assert parse_ack(ack_bytes(77)) == 77
    with pytest.raises(MessageError, match="8-byte acks"):
        parse_ack(b"JACK\x01")


class Listener:
    """Another host on the lab network: subscribes to the board and keeps its telemetry,
    decoded by the wire codec, by the board's time stamp."""

    def __init__(self, emu: EmulatorServer) -> None:
        _, host, port = emu.endpoints[0]
        self.board = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.frames: dict[int, Telemetry] = {}
        self._seq = 0

    def listen(self, seconds: float) -> None:
        """Keep the subscription alive and record for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._seq += 1
            self.sock.sendto(encode(Packet(0, self._seq, 0, Heartbeat())), self.board)
            stop = min(end, time.monotonic() + 0.2)
            while time.monotonic() < stop:
                try:
                    packet = decode(self.sock.recv(2048), from_board=True)
                except TimeoutError:
                    continue
                if isinstance(packet.message, Telemetry):
                    self.frames[packet.timestamp_us] = packet.message

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


def test_binary_telemetry_carries_the_boards_values(tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, emu):
        listener = Listener(emu)
        client = WsClient(server)
        try:
            listener.listen(0.5)
            seen: list[dict[str, Any]] = []
            deadline = time.monotonic() + 10
            while len(seen) < 5:
                assert time.monotonic() < deadline, "no binary telemetry from the console"
                state = client.board_state(lambda b: True)
                seen.append(state["frame"])
                assert client.last_frame is not None and client.last_frame.kind == "telemetry"
                listener.listen(0.05)
            listener.listen(0.2)
        finally:
            client.close()
            listener.close()
        matched = 0
        for frame in seen:
            raw = listener.frames.get(frame["values"]["board_time_us"])
            if raw is None:
                continue  # a datagram the listener's socket missed
            matched += 1
            for name, value in asdict(raw).items():
                if name == "temp_c":
                    assert frame["values"][name] == pytest.approx(value, abs=0.005)
                else:
                    assert frame["values"][name] == value, name
            assert frame["faults"] == [f.name for f in Fault if f and raw.faults & f]
            assert frame["armed"] is raw.armed
        assert matched >= 3, f"{matched} of {len(seen)} frames found among the board's datagrams"


def browsers(server: ConsoleServer) -> list[dict[str, Any]]:
    reply = httpx.get(f"{server.base_url}/api/browsers", params={"token": TOKEN}, timeout=5)
    assert reply.status_code == 200, reply.text
    found: list[dict[str, Any]] = reply.json()["browsers"]
    return found


def test_a_slow_reader_gets_the_latest_values_and_skips_are_counted(tmp_path: Path) -> None:
    with running_console(tmp_path / "flash", telemetry_hz=50.0) as (server, emu):
        ws = connect(f"ws://{server.host}:{server.port}/ws?token={TOKEN}", proxy=None)
        listener = Listener(emu)
        layouts: dict[str, dict[str, Any]] = {}

        def receive(timeout: float) -> Any:
            """The next binary frame decoded (None for a text message, kept if a layout)."""
            data = ws.recv(timeout=timeout)
            if isinstance(data, str):
                msg = json.loads(data)
                if msg["type"] == "layout":
                    layouts[msg["kind"]] = msg
                return None
            return decode_frame(data, layouts)

        def next_frame(timeout: float = 5.0) -> Any:
            deadline = time.monotonic() + timeout
            while True:
                frame = receive(max(0.01, deadline - time.monotonic()))
                if frame is None or frame.kind != "telemetry":
                    continue
                if frame.message["boards"]["Bench"]["frame"]:
                    return frame

        try:
            first = next_frame()
            # No ack: the page is busy. The server sends at most WINDOW frames meanwhile and
            # keeps only the newest tick of each kind, counting the ones it skipped.
            counts = []
            for _ in range(4):
                time.sleep(0.4)
                (mine,) = browsers(server)
                assert mine["in_flight"] <= WINDOW and mine["pending"] <= len(KINDS), mine
                assert mine["queued_messages"] <= 2, mine
                counts.append(mine["skipped"]["telemetry"])
            assert counts == sorted(counts) and counts[-1] - counts[0] >= 20, counts
            sent_while_stalled = mine["sent"]["telemetry"]
            assert sent_while_stalled <= WINDOW, mine

            # Read what arrived (nothing more comes unacknowledged), then ack it: the next
            # frame is the newest tick, not an old one.
            last_seq = first.seq
            while True:
                try:
                    stale = receive(0.3)
                except TimeoutError:
                    break
                if stale is not None:
                    last_seq = max(last_seq, stale.seq)
            ws.send(ack_bytes(last_seq))
            latest = next_frame()
            listener.listen(0.3)
        finally:
            ws.close()
            listener.close()
        assert latest.skipped >= counts[-1]
        then = first.message["boards"]["Bench"]["frame"]["values"]["board_time_us"]
        now = latest.message["boards"]["Bench"]["frame"]["values"]["board_time_us"]
        assert now - then > 1_400_000, "the frame after the stall is an old tick"
        # ... and as fresh as the board's datagrams heard right after it (a tick is 20 ms).
        heard_after = min(listener.frames)
        assert now > heard_after - 300_000, (now, heard_after)


@needs_chromium
async def test_a_busy_page_shows_the_ticks_skipped_for_it(tmp_path: Path) -> None:
    """The page's main thread blocked for 1.5 s (no frame drawn, none acknowledged): the
    server skips the ticks meanwhile, and the page shows the count its next frame carries."""
    from playwright.async_api import async_playwright, expect

    with running_console(tmp_path / "flash") as (server, _emu):
        async with async_playwright() as pw:
            browser = await launch(pw)
            page = await browser.new_page()
            await page.goto(server.url)
            await expect(page.locator("#link-state")).to_have_text("live", timeout=10_000)
            skipped = page.locator("#telemetry-skipped")
            await expect(skipped).to_have_text(re.compile(r"^\d+ skipped$"), timeout=10_000)
            before = int((await skipped.text_content() or "0").split()[0])
            await page.evaluate(
                "() => { const t = performance.now(); while (performance.now() - t < 1500) {} }"
            )
            # The frames still in flight when the block began arrive first, with counts a few
            # ticks on (under load the first change read 6 against 2): wait for the frame sent
            # after the block, which carries the block's skips.
            await page.wait_for_function(
                "(before) => parseInt(document.querySelector('#telemetry-skipped')"
                ".textContent) > before + 20",
                arg=before,
                timeout=10_000,
            )
            after = int((await skipped.text_content() or "0").split()[0])
            (mine,) = browsers(server)
            await browser.close()
    # 25 Hz for 1.5 s, at most two frames in flight: over 20 ticks skipped, and the page's
    # count is the server's.
    assert after - before > 20, (before, after)
    assert mine["skipped"]["telemetry"] >= after
