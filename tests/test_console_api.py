"""The console's HTTP and websocket API against a real uvicorn and the real emulator (loopback).

Covers the token, the schema, config round trips and refusals (by the console and by the
board), MOVE/STOP/Clear, the one-operator rules, release on disconnect, malformed messages,
config files and the flows statistics.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import fields
from pathlib import Path

import httpx
import pytest
from fastapi.routing import APIRoute
from starlette.routing import BaseRoute
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from console.app import create_app
from console.serve import ConsoleServer
from drivers.messages import CONFIG_LIMITS, Ack, BoardConfig, ErrorCode, MsgType
from sim.server import EmulatorServer
from tests.console_harness import TOKEN, RawHost, WsClient, running_console

DEFAULTS = {f.name: getattr(BoardConfig(), f.name) for f in fields(BoardConfig)}


@pytest.fixture
def console(tmp_path: Path) -> Iterator[tuple[ConsoleServer, EmulatorServer]]:
    with running_console(tmp_path / "flash") as running:
        yield running


@pytest.fixture
def server(console: tuple[ConsoleServer, EmulatorServer]) -> ConsoleServer:
    return console[0]


@pytest.fixture
def http(server: ConsoleServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.base_url, params={"token": TOKEN}, timeout=5) as client:
        yield client


@pytest.fixture
def ws(server: ConsoleServer) -> Iterator[WsClient]:
    client = WsClient(server)
    yield client
    client.close()


def operator(server: ConsoleServer) -> WsClient:
    client = WsClient(server)
    assert client.request("take_control")["ok"]
    return client


def board_config(client: WsClient) -> dict[str, int]:
    reply = client.request("request_config", board="Bench")
    assert reply["ok"], reply
    config: dict[str, int] = reply["result"]["config"]
    return config


# -- access ------------------------------------------------------------------------------------


def test_every_request_needs_the_token(server: ConsoleServer) -> None:
    with httpx.Client(base_url=server.base_url, timeout=5) as bare:
        for path in ("/", "/api/boards", "/api/schema", "/static/app.js"):
            response = bare.get(path)
            assert response.status_code == 401, path
            assert "token" in response.json()["error"]["message"]
        assert bare.get("/api/boards", params={"token": "wrong"}).status_code == 401
        first = bare.get("/", params={"token": TOKEN})
        assert first.status_code == 200 and "JIMI console" in first.text
        # The first visit set the cookie: later requests need no query parameter.
        assert bare.get("/api/boards").status_code == 200
    url = f"ws://{server.host}:{server.port}/ws?token=wrong"
    with connect(url, proxy=None) as sock, pytest.raises(ConnectionClosed) as closed:
        sock.recv(timeout=3)
    assert closed.value.rcvd is not None
    assert closed.value.rcvd.code == 4401 and "token" in closed.value.rcvd.reason


def test_websocket_from_another_origin_is_refused(server: ConsoleServer) -> None:
    url = f"ws://{server.host}:{server.port}/ws?token={TOKEN}"
    with (
        connect(url, proxy=None, origin="http://evil.example") as sock,  # type: ignore[arg-type]
        pytest.raises(ConnectionClosed) as closed,
    ):
        sock.recv(timeout=3)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4403


def http_routes(routes: Sequence[BaseRoute]) -> set[tuple[str, str]]:
    """(path, method) of every HTTP operation, included routers too (none has a prefix)."""
    found = set()
    for route in routes:
        if isinstance(route, APIRoute):
            # OpenAPI writes a path parameter without its converter: {path:path} is {path}.
            path = re.sub(r"\{(\w+):\w+\}", r"{\1}", route.path)
            found |= {(path, method.lower()) for method in route.methods}
        # FastAPI 0.16x wraps an included router; older versions copied its routes in.
        inner = getattr(route, "original_router", None)
        if inner is not None:
            found |= http_routes(inner.routes)
    return found


def test_openapi_lists_every_http_route(server: ConsoleServer, http: httpx.Client) -> None:
    assert httpx.get(f"{server.base_url}/openapi.json", timeout=5).status_code == 401
    paths = http.get("/openapi.json").json()["paths"]
    app = create_app(server.settings)  # the same routes; its lifespan never runs
    routes = http_routes(app.routes)
    assert ("/scope", "get") in routes and ("/api/flows", "get") in routes
    listed = {(path, method) for path, ops in paths.items() for method in ops}
    # /docs documents the others; everything else is an operation of the API.
    assert routes - {("/docs", "get")} == listed
    assert {"/api/boards", "/api/boards/{name}", "/api/config/check"} <= set(paths)


def test_schema_serves_the_firmware_limits(http: httpx.Client) -> None:
    schema = http.get("/api/schema").json()
    served = [(f["name"], f["low"], f["high"], f["unit"]) for f in schema["config_fields"]]
    assert served == [(lim.name, lim.low, lim.high, lim.unit) for lim in CONFIG_LIMITS]
    names = {f["name"] for f in schema["telemetry_fields"]}
    assert {"position", "twin_pos", "deflection", "v_supply_mv", "board_time_us"} <= names
    assert [f["label"] for f in schema["faults"]][:5] == [
        "Overcurrent", "Overtemp", "Overvoltage", "Motor Stall", "Emerg. Stop",
    ]  # fmt: skip


def test_boards_are_discovered_by_name(http: httpx.Client) -> None:
    boards = http.get("/api/boards").json()["boards"]
    assert [b["name"] for b in boards] == ["Bench"]
    assert boards[0]["online"] and boards[0]["config"] == DEFAULTS
    assert http.get("/api/boards/Nope").status_code == 404


# -- config ------------------------------------------------------------------------------------


def test_config_round_trip(server: ConsoleServer, http: httpx.Client, ws: WsClient) -> None:
    op = operator(server)
    try:
        edited = {**DEFAULTS, "pos_p_gain": 123_456, "pos_d_gain": 77, "sine_period_ms": 800}
        reply = op.request("write_config", board="Bench", config=edited)
        assert reply["ok"], reply
        assert reply["result"]["config"] == edited
        # Every viewer is told what the board now holds.
        pushed = ws.wait(lambda m: m["type"] == "config")
        assert pushed["config"] == edited
        assert board_config(ws) == edited
        fresh = http.get("/api/boards/Bench", params={"fresh": "true"}).json()
        assert fresh["config"] == edited
        # Flash round trip: save, change, load back.
        assert op.request("save_flash", board="Bench")["ok"]
        assert op.request("write_config", board="Bench", config=DEFAULTS)["ok"]
        loaded = op.request("load_flash", board="Bench")
        assert loaded["ok"] and loaded["result"]["config"] == edited
    finally:
        op.close()


def test_out_of_range_write_is_refused_and_changes_nothing(server: ConsoleServer) -> None:
    op = operator(server)
    try:
        before = board_config(op)
        bad = {**DEFAULTS, "pos_p_gain": 200_000_000}
        reply = op.request("write_config", board="Bench", config=bad)
        assert not reply["ok"]
        assert reply["error"]["code"] == "OUT_OF_RANGE"
        assert reply["error"]["field"] == "pos_p_gain"
        assert "100000000" in reply["error"]["message"]
        inconsistent = {**DEFAULTS, "min_position": 10, "max_position": 5}
        reply = op.request("write_config", board="Bench", config=inconsistent)
        assert reply["error"]["code"] == "INCONSISTENT"
        assert board_config(op) == before
    finally:
        op.close()


def test_board_refusal_reports_the_board_code(
    console: tuple[ConsoleServer, EmulatorServer],
) -> None:
    server, emu = console
    op = operator(server)
    other = RawHost(emu)
    try:
        # A long watchdog so the other host can hold the board without heartbeats.
        slow = {**DEFAULTS, "watchdog_ms": 10_000}
        assert op.request("write_config", board="Bench", config=slow)["ok"]
        ack = other.request(MsgType.MOVE)
        assert isinstance(ack, Ack) and ack.status == ErrorCode.OK
        reply = op.request("write_config", board="Bench", config={**slow, "pos_p_gain": 5})
        assert not reply["ok"]
        assert reply["error"] == {
            "code": "NOT_HOLDER",
            "field": None,
            "message": reply["error"]["message"],
            "source": "board",
        }
        moved = op.request("move", board="Bench")
        assert moved["error"]["code"] == "NOT_HOLDER" and moved["error"]["source"] == "board"
        assert board_config(op) == slow
    finally:
        other.request(MsgType.STOP)
        other.close()
        op.close()


def test_config_files_are_checked(http: httpx.Client) -> None:
    good = {"format": "jimi-board-config", "version": 1, "board": "Bench", "config": DEFAULTS}
    response = http.post("/api/config/check", content=json.dumps(good))
    assert response.status_code == 200 and response.json()["config"] == DEFAULTS
    cases = {
        b"{not json": ("BAD_FILE", None),
        json.dumps({**good, "format": "other"}).encode(): ("BAD_FILE", None),
        json.dumps({**good, "config": {**DEFAULTS, "stall_ms": 1}}).encode(): (
            "OUT_OF_RANGE", "stall_ms",
        ),
        json.dumps({**DEFAULTS, "pos_p_gain": 1.5}).encode(): ("BAD_CONFIG", "pos_p_gain"),
        json.dumps({**DEFAULTS, "enable_bcast": True}).encode(): ("BAD_CONFIG", "enable_bcast"),
        json.dumps({**DEFAULTS, "spare": 1}).encode(): ("BAD_CONFIG", "spare"),
    }  # fmt: skip
    for body, (code, field) in cases.items():
        response = http.post("/api/config/check", content=body)
        assert response.status_code == 400, body
        error = response.json()["error"]
        assert (error["code"], error["field"]) == (code, field), body


# -- motion and control ------------------------------------------------------------------------


def test_move_stop_and_clear(server: ConsoleServer, ws: WsClient) -> None:
    op = operator(server)
    try:
        assert op.request("move", board="Bench")["ok"]
        assert ws.board_state(lambda b: b["frame"]["armed"] and b["holding"])
        # STOP is everyone's: the viewer stops the operator's board.
        assert ws.request("stop", board="Bench")["ok"]
        stopped = ws.board_state(lambda b: not b["frame"]["armed"])
        assert "EMERGENCY_STOP" in stopped["frame"]["faults"]
        assert ws.request("clear_faults", board="Bench")["error"]["code"] == "NOT_OPERATOR"
        assert op.request("clear_faults", board="Bench")["ok"]
        assert ws.board_state(lambda b: b["frame"]["faults"] == [])
        # A setpoint needs an armed board held by this console.
        assert op.request("command", board="Bench", mode="POSITION")["error"]["code"] == "NOT_ARMED"
        assert op.request("move", board="Bench")["ok"]
        sent = op.request("command", board="Bench", mode="POSITION", position=1000)
        assert sent["ok"]
        ws.board_state(lambda b: b["frame"]["values"]["req_targ_pos"] == 1000)
        assert op.request("stop")["result"]["stopped"] == ["Bench"]  # no board: all of them
    finally:
        op.close()


def test_one_operator_at_a_time(server: ConsoleServer) -> None:
    first, second = operator(server), WsClient(server)
    try:
        refused = second.request("take_control")
        assert refused["error"]["code"] == "CONTROL_HELD"
        assert second.request("move", board="Bench")["error"]["code"] == "NOT_OPERATOR"
        cfg = second.request("write_config", board="Bench", config=DEFAULTS)
        assert cfg["error"]["code"] == "NOT_OPERATOR"
        assert first.request("move", board="Bench")["ok"]
        assert second.request("take_control", force=True)["ok"]
        told = first.wait(lambda m: m["type"] == "control" and not m["you_are_operator"])
        assert told["operator"] == second.session and "taken over" in told["reason"]
        assert first.request("move", board="Bench")["error"]["code"] == "NOT_OPERATOR"
        # The takeover released the board: its watchdog disarms it.
        state = second.board_state(lambda b: not b["frame"]["armed"], timeout=2)
        assert "WATCHDOG" in state["frame"]["faults"] and not state["holding"]
        assert second.request("release_control")["ok"]
        assert first.request("take_control")["ok"]
    finally:
        first.close()
        second.close()


def test_operator_leaving_releases_the_board(server: ConsoleServer, ws: WsClient) -> None:
    op = operator(server)
    assert op.request("move", board="Bench")["ok"]
    ws.board_state(lambda b: b["frame"]["armed"])
    op.close()
    control = ws.wait(lambda m: m["type"] == "control")
    assert control["operator"] is None and "disconnected" in control["reason"]
    state = ws.board_state(lambda b: not b["frame"]["armed"], timeout=2)
    assert "WATCHDOG" in state["frame"]["faults"] and not state["holding"]


def test_released_board_with_a_long_watchdog_disarms_by_its_watchdog(
    server: ConsoleServer, ws: WsClient
) -> None:
    op = operator(server)
    # Listening heartbeats (every 0.5 s, hold clear) never feed a watchdog, even a 2 s one.
    assert op.request("write_config", board="Bench", config={**DEFAULTS, "watchdog_ms": 2000})["ok"]
    assert op.request("move", board="Bench")["ok"]
    ws.board_state(lambda b: b["frame"]["armed"])
    op.close()
    state = ws.board_state(lambda b: not b["frame"]["armed"], timeout=5)
    assert "WATCHDOG" in state["frame"]["faults"]
    assert "EMERGENCY_STOP" not in state["frame"]["faults"]


# -- malformed input ---------------------------------------------------------------------------


def test_malformed_messages_get_an_error_and_change_nothing(server: ConsoleServer) -> None:
    op = operator(server)
    try:
        before = board_config(op)
        bad: list[tuple[str | bytes, str]] = [
            ("not json", "BAD_MESSAGE"),
            ("[1, 2]", "BAD_MESSAGE"),
            (b"\x00\x01binary", "BAD_MESSAGE"),
            (json.dumps({"no": "type"}), "UNKNOWN_TYPE"),
            (json.dumps({"type": "launch_rockets"}), "UNKNOWN_TYPE"),
            (json.dumps({"type": "move"}), "BAD_MESSAGE"),
            (json.dumps({"type": "move", "board": 3}), "BAD_MESSAGE"),
            (json.dumps({"type": "move", "board": "Bench", "extra": 1}), "BAD_MESSAGE"),
            (json.dumps({"type": "move", "board": "Nope"}), "UNKNOWN_BOARD"),
            (json.dumps({"type": "take_control", "force": "yes"}), "BAD_MESSAGE"),
            (json.dumps({"type": "command", "board": "Bench", "mode": "WARP"}), "BAD_MESSAGE"),
            (json.dumps({"type": "command", "board": "Bench", "mode": "PWM", "position": 1.5}),
             "BAD_MESSAGE"),
            (json.dumps({"type": "write_config", "board": "Bench", "config": [1]}), "BAD_CONFIG"),
            (json.dumps({"type": "write_config", "board": "Bench", "config": {"pos_p_gain": 1}}),
             "BAD_CONFIG"),
            ("x" * 20_000, "BAD_MESSAGE"),
        ]  # fmt: skip
        for text, code in bad:
            op.send_raw(text)
            reply = op.wait(lambda m: m["type"] == "reply")
            assert not reply["ok"] and reply["error"]["code"] == code, (text[:40], reply)
        # An id is echoed when it can be read, even from a refused message.
        op.send_raw(json.dumps({"type": "move", "id": 99}))
        assert op.wait(lambda m: m["type"] == "reply")["id"] == 99
        assert op.request("ping")["ok"]
        assert board_config(op) == before
        state = op.board_state(lambda b: True)
        assert not state["frame"]["armed"] and state["frame"]["faults"] == []
    finally:
        op.close()


def test_flows_report_rates_and_compute_times(http: httpx.Client, ws: WsClient) -> None:
    flows = ws.wait(lambda m: m["type"] == "flows" and m["flows"][0]["runs"] > 50)["flows"]
    by_name = {f["name"]: f for f in flows}
    assert {"Bench.telemetry", "Bench.joint_angle_rad", "Bench.deflection_rad",
            "Bench.electrical_power_w"} <= set(by_name)  # fmt: skip
    assert by_name["Bench.telemetry"]["rate_hz"] > 200
    assert by_name["Bench.joint_angle_rad"]["p99_us"] > 0
    assert all(f["errors"] == 0 and f["last_error"] is None for f in flows)
    state = ws.board_state(lambda b: True)
    assert state["counters"]["telemetry_hz"] > 200
    assert set(state["derived"]) >= {"joint_angle_rad", "deflection_rad", "electrical_power_w"}
    assert http.get("/api/flows").json()["flows"][0]["name"] == "Bench.telemetry"


def test_silent_board_shows_its_telemetry_age(server: ConsoleServer, ws: WsClient) -> None:
    op = operator(server)
    try:
        quiet = {**DEFAULTS, "enable_bcast": 0}
        assert op.request("write_config", board="Bench", config=quiet)["ok"]
        assert ws.board_state(lambda b: b["age_ms"] > 1200)["counters"]["telemetry_hz"] == 0
        assert op.request("write_config", board="Bench", config=DEFAULTS)["ok"]
        assert ws.board_state(lambda b: b["age_ms"] < 100)
    finally:
        op.close()
