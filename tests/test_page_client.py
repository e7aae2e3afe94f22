"""The console's page client (console/page_client.py) against a real console on loopback."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from console.errors import ConsoleError
from console.page_client import PageClient, ws_url
from tests.console_harness import running_console


def test_the_websocket_url_comes_from_the_page_url() -> None:
    page = "http://127.0.0.1:8080/?token=abc"
    assert ws_url(page) == "ws://127.0.0.1:8080/ws?token=abc"
    assert ws_url(page, telemetry=False) == "ws://127.0.0.1:8080/ws?token=abc&telemetry=off"
    with pytest.raises(ConsoleError, match=r"http://HOST:PORT/\?token="):
        ws_url("127.0.0.1:8080")


def test_requests_frames_and_bounded_waits(tmp_path: Path) -> None:
    with running_console(tmp_path / "flash") as (server, _emu):
        page = PageClient(ws_url(server.url))
        try:
            welcome = page.wait(lambda m: m["type"] == "welcome")
            # Binary telemetry frames are decoded with their layout and acknowledged: the
            # console keeps sending them (it holds back frames a page has not acked).
            for _ in range(3):
                page.wait(lambda m: m["type"] == "telemetry", timeout=5.0)
            assert page.last_frame is not None and page.last_frame.kind == "telemetry"
            assert "telemetry" in page.layouts
            reply = page.request("take_control")
            assert reply["ok"] and reply["request"] == "take_control"
            refused = page.request("move", board="Nowhere")
            assert not refused["ok"] and refused["error"]["code"]  # a refusal is a reply
            with pytest.raises(ConsoleError, match="no matching message from the console") as err:
                page.wait(lambda m: m["type"] == "no such message", timeout=0.2)
            assert err.value.code == "NO_MESSAGE"
            assert welcome["session"]
        finally:
            page.close()
        quiet = PageClient(ws_url(server.url, telemetry=False))
        try:
            assert quiet.request("take_control", force=True)["ok"]
            time.sleep(0.3)  # some 30 telemetry frames' time
            quiet.drain()
            assert quiet.last_frame is None  # replies and JSON only: no binary frame came
        finally:
            quiet.close()
