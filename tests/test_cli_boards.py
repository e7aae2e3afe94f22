"""``--boards HOST:PORT/STOPPORT``: the board's STOP-only port on the command line, parsed in
one place, and a console STOP that reaches the STOP port of an emulated board."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from backend.child_process import ChildProcess
from console.boards import BoardEndpoint
from console.cli import UsageError, build_parser, parse_board
from console.page_client import ws_url
from console.serve import announced_url
from console.soak import Operator
from drivers.messages import Fault
from sim.server import EmulatorServer


def test_a_board_with_and_without_its_stop_port() -> None:
    assert parse_board("127.0.0.1:17000") == BoardEndpoint("127.0.0.1", 17000)
    assert parse_board("127.0.0.1:17000/18000") == BoardEndpoint("127.0.0.1", 17000, 18000)
    assert parse_board("lab-hip.local:17000/18000").stop_port == 18000
    args = build_parser().parse_args(["console", "--boards", "h:1/2", "h:3"])
    assert [parse_board(text) for text in args.boards] == [
        BoardEndpoint("h", 1, 2),
        BoardEndpoint("h", 3),
    ]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("127.0.0.1", "expected HOST:PORT"),
        ("127.0.0.1:x/18000", "port of '127.0.0.1:x' is not a number (expected HOST:PORT/"),
        ("127.0.0.1:17000/", "STOP port of '127.0.0.1:17000/' is not a number"),
        ("127.0.0.1:17000/stop", "expected HOST:PORT/STOPPORT"),
        ("127.0.0.1:17000/70000", "must be in 1..65535"),
        ("127.0.0.1:17000/17000", "differ from 17000"),
    ],
)
def test_bad_boards_say_what_is_allowed(text: str, says: str) -> None:
    with pytest.raises(UsageError) as err:
        parse_board(text)
    assert says in str(err.value)


def test_console_stop_reaches_the_stop_port_of_an_emulated_board(tmp_path: Path) -> None:
    with EmulatorServer("bench", port=0, physics_hz=500, flash_dir=tmp_path) as server:
        (name, host, port), (_, _, stop_port) = server.endpoints[0], server.stop_endpoints[0]
        fw = server.firmware(name)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
        cmd = [
            sys.executable, "-m", "console.cli", "console", "--boards",
            f"{host}:{port}/{stop_port}", "--port", "0", "--state-dir", str(tmp_path),
        ]  # fmt: skip
        with ChildProcess(cmd, name="the console", env=env) as proc:
            op = Operator(ws_url(proc.ready(announced_url, 30.0), telemetry=False))
            try:
                assert op.request("take_control")["ok"]
                assert op.request("move", board=name)["ok"]
                assert fw.armed and server.stats().stop_port_stops == 0
                assert op.request("stop")["ok"]
            finally:
                op.close()
            deadline = time.monotonic() + 5.0
            while server.stats().stop_port_stops == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            stats = server.stats()
    assert stats.stop_port_stops >= 1 and stats.stop_port_refused == 0
    assert not fw.armed and fw.faults & Fault.EMERGENCY_STOP
