"""The jog path end to end: websocket jog messages, the console's lease, the emulated board.

A real console on loopback and the real bench emulator. The board's own telemetry says
where its target is (``target_pos``, the clamped setpoint the firmware's PID follows), so
these tests see what the board was told, not what the console meant to tell it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from console.jog import JOG_PERIOD_S, LEASE_TIMEOUT_S
from console.serve import ConsoleServer
from tests.console_harness import TOKEN, WsClient, running_console

#: How long a stopped target must stay put to count as stopped [s].
STILL_S = 0.4


@pytest.fixture
def console(tmp_path: Path) -> Iterator[ConsoleServer]:
    with running_console(tmp_path / "flash") as (server, _emu):
        yield server


def operator(server: ConsoleServer) -> WsClient:
    """A session in control with the bench armed, with the longest watchdog: when the
    operator leaves, the console releases the board, which then holds for 10 s before its
    watchdog disarms it (long enough to see the jog stop on a loaded machine)."""
    client = WsClient(server)
    config = httpx.get(
        f"{server.base_url}/api/boards/Bench", params={"token": TOKEN, "fresh": "true"}, timeout=5
    ).json()["config"]
    assert client.request("take_control")["ok"]
    reply = client.request("write_config", board="Bench", config={**config, "watchdog_ms": 10_000})
    assert reply["ok"], reply
    assert client.request("move", board="Bench")["ok"]
    client.board_state(lambda s: s["frame"]["armed"] and s["holding"])
    return client


def fresh(client: WsClient) -> dict[str, Any]:
    """The bench's next telemetry after everything already queued (not a stale one)."""
    drain(client)
    return client.board_state(lambda s: True)


def target(client: WsClient) -> int:
    """The board's present target [counts]."""
    value: int = fresh(client)["frame"]["values"]["target_pos"]
    return value


def drain(client: WsClient) -> None:
    """Read what is queued (a client that stops reading would make closing it stall)."""
    client.drain()


def jog(client: WsClient, lease: int, stick: float, seconds: float) -> list[dict[str, Any]]:
    """Hold the deadman for ``seconds``, renewing at the command rate; return the first reply."""
    first = client.request("jog", lease=lease, deadman=True, axes={"Bench": stick})
    assert first["ok"], first
    renewal = json.dumps({"type": "jog", "lease": lease, "deadman": True, "axes": {"Bench": stick}})
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(JOG_PERIOD_S)
        client.send_raw(renewal)
        drain(client)
    return [first]


def wait_still(client: WsClient, timeout: float = 5.0) -> int:
    """Poll the board's target until it has not changed for ``STILL_S``; return it."""
    deadline = time.monotonic() + timeout
    value, since = target(client), time.monotonic()
    while time.monotonic() < deadline:
        now_value = target(client)
        if now_value != value:
            value, since = now_value, time.monotonic()
        elif time.monotonic() - since >= STILL_S:
            return value
    raise AssertionError(f"the board's target kept moving for {timeout} s")


def test_viewers_and_bad_jogs_are_refused(console: ConsoleServer) -> None:
    viewer = WsClient(console)
    reply = viewer.request("jog", lease=1, deadman=True, axes={"Bench": 0.5})
    assert not reply["ok"] and reply["error"]["code"] == "NOT_OPERATOR"
    assert viewer.request("take_control")["ok"]
    # Held by nobody yet: MOVE first.
    reply = viewer.request("jog", lease=1, deadman=True, axes={"Bench": 0.5})
    assert reply["error"]["code"] == "NOT_ARMED", reply
    for raw, field in [
        ('{"type":"jog","id":9,"lease":2,"deadman":true,"axes":{"Bench":NaN}}', "axes"),
        ('{"type":"jog","id":9,"lease":2,"deadman":true,"axes":{"Bench":1e999}}', "axes"),
        ('{"type":"jog","id":9,"lease":2,"deadman":true,"axes":{"Bench":1e12}}', "axes"),
        ('{"type":"jog","id":9,"lease":2,"deadman":true,"axes":{"Bench":"1"}}', "axes"),
        ('{"type":"jog","id":9,"lease":0,"deadman":true}', "lease"),
        ('{"type":"jog","id":9,"lease":99999999999999,"deadman":true}', "lease"),
        ('{"type":"jog","id":9,"lease":2,"deadman":"yes"}', "deadman"),
        ('{"type":"jog","id":9,"lease":2,"deadman":true,"speed":3}', "speed"),
    ]:
        viewer.send_raw(raw)
        reply = viewer.wait(lambda m: m["type"] == "reply" and m["id"] == 9)
        assert reply["error"]["code"] == "BAD_MESSAGE" and reply["error"]["field"] == field, raw
    reply = viewer.request("jog", lease=2, deadman=True, axes={"Nowhere": 0.5})
    assert reply["error"]["code"] == "UNKNOWN_BOARD"
    viewer.close()


def test_jog_moves_within_rate_holds_on_release_and_never_resumes(
    console: ConsoleServer,
) -> None:
    client = operator(console)
    start = wait_still(client)
    t0 = time.monotonic()
    first = jog(client, 1, -1.0, 0.5)[0]["result"]
    assert first["active"] and first["lease"] == 1
    limits = first["limits"]["Bench"]
    assert limits["low"] < start < limits["high"]
    moving = target(client)
    elapsed = time.monotonic() - t0
    assert moving < start, "a negative stick lowers the target"
    # Never faster than the rate (one extra step of slack for the first period).
    assert start - moving <= limits["rate_counts_s"] * (elapsed + 2 * JOG_PERIOD_S)
    released = client.request("jog", lease=1, deadman=False)
    assert released["ok"] and not released["result"]["active"]
    held = wait_still(client, timeout=1.0 + STILL_S)
    # It holds where the jog left it: at most the steps in flight after the last look.
    assert held <= moving
    assert moving - held <= limits["rate_counts_s"] * 0.5
    # The same lease never jogs again, even with the deadman held.
    again = client.request("jog", lease=1, deadman=True, axes={"Bench": -1.0})
    assert again["error"]["code"] == "JOG_ENDED", again
    time.sleep(3 * JOG_PERIOD_S)
    assert target(client) == held
    client.close()


def test_lease_expires_without_renewals_and_stop_ends_a_jog(console: ConsoleServer) -> None:
    client = operator(console)
    start = wait_still(client)
    # One press, then silence (a frozen page): the lease runs out by itself.
    assert client.request("jog", lease=5, deadman=True, axes={"Bench": -1.0})["ok"]
    held = wait_still(client, timeout=LEASE_TIMEOUT_S + 2.0)
    rate = client.request("jog", lease=6, deadman=False)  # a release of nothing: fine
    assert rate["ok"]
    moved = start - held
    assert moved > 0
    reply = client.request("jog", lease=5, deadman=True, axes={"Bench": -1.0})
    assert reply["error"]["code"] == "JOG_ENDED" and "expired" in reply["error"]["message"]
    # STOP (anyone's) ends a jog at once; the next press is a new lease.
    jog(client, 7, -1.0, 0.1)
    assert client.request("stop", board="Bench")["ok"]
    stopped = client.request("jog", lease=7, deadman=True, axes={"Bench": -1.0})
    assert stopped["error"]["code"] == "NOT_ARMED", stopped
    # Armed again, the stopped lease still does not resume.
    assert client.request("clear_faults", board="Bench")["ok"]
    assert client.request("move", board="Bench")["ok"]
    stopped = client.request("jog", lease=7, deadman=True, axes={"Bench": -1.0})
    assert stopped["error"]["code"] == "JOG_ENDED", stopped
    client.close()


def test_the_range_holds_at_full_stick(console: ConsoleServer) -> None:
    client = operator(console)
    start = wait_still(client)
    first = jog(client, 1, 1.0, 1.5)[0]["result"]  # 1.5 s at full stick would pass the top
    high = first["limits"]["Bench"]["high"]
    assert high < start + first["limits"]["Bench"]["rate_counts_s"] * 1.5
    seen = [target(client) for _ in range(5)]
    # Up to the limit and not beyond; the swinging link may block it a little below.
    assert start + (high - start) / 2 < max(seen) <= high, (start, seen, high)
    client.request("jog", lease=1, deadman=False)
    client.close()


def test_closing_the_socket_ends_the_lease(console: ConsoleServer) -> None:
    client = operator(console)
    watcher = WsClient(console)
    start = wait_still(watcher)
    jog(client, 1, -1.0, 0.3)
    client.close()  # gone mid-jog, deadman "held"
    held = wait_still(watcher, timeout=3.0)
    assert held < start
    # The lease ended because its operator left (or, on a slow close, by its timeout).
    assert watcher.request("take_control")["ok"]
    ended = watcher.request("jog", lease=1, deadman=False)["result"]["ended"]
    assert "no longer the operator" in ended or "expired" in ended, ended
    # No command reaches the board any more (its last applied command stays the same).
    last_cmd = fresh(watcher)["frame"]["values"]["last_cmd_seq"]
    time.sleep(LEASE_TIMEOUT_S)
    state = fresh(watcher)
    assert state["frame"]["armed"], "the board must still be armed for this check to mean much"
    assert state["frame"]["values"]["last_cmd_seq"] == last_cmd
    assert state["frame"]["values"]["target_pos"] == held
    watcher.close()
