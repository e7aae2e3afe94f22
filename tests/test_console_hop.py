"""The hop panel end to end: the websocket's hop_start / hop_stop, the console's clients, the
real boom emulator over loopback UDP with its motion capture, and the page's plot data.

The emulated boards' own telemetry (``armed``, ``last_cmd_seq``) says whether the boards
were stopped and whether any command reached them after the stop.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from console.boards import BoardEndpoint
from console.cli import UsageError, build_parser
from console.errors import ConsoleError
from console.hop_panel_mocap import embed_mocap
from console.hop_setup import hop_params
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from sim.server import EmulatorServer
from tests.console_harness import TOKEN, WsClient
from tests.test_hop import HOP_KEYS


@contextmanager
def hop_emulator(
    flash_dir: Path, mocap: bool = True
) -> Iterator[tuple[EmulatorServer, ConsoleSettings]]:
    """The boom emulator set up for hopping, its motion capture, and the settings of a
    console on both (a test may start and stop consoles on it)."""
    emu = EmulatorServer("boom", host="127.0.0.1", port=0, params=hop_params(), flash_dir=flash_dir)
    embedded = embed_mocap(emu)
    try:
        with emu:
            endpoints = tuple(BoardEndpoint(host, port) for _, host, port in emu.endpoints)
            yield (
                emu,
                ConsoleSettings(
                    endpoints, TOKEN, twin_mount="boom", mocap=embedded.address if mocap else None
                ),
            )
    finally:
        embedded.close()


@contextmanager
def hop_console(
    flash_dir: Path, mocap: bool = True
) -> Iterator[tuple[ConsoleServer, EmulatorServer]]:
    """The boom emulator set up for hopping, its motion capture, and a console on both."""
    with (
        hop_emulator(flash_dir, mocap) as (emu, settings),
        ConsoleServer(settings, port=0) as server,
    ):
        yield server, emu


@pytest.fixture
def console(tmp_path: Path) -> Iterator[ConsoleServer]:
    with hop_console(tmp_path / "flash") as (server, _emu):
        yield server


def plot_samples(client: WsClient, seconds: float, enough: int = 10**9) -> dict[str, list[float]]:
    """Every ``hop`` plot column received within ``seconds`` (or until ``enough`` samples)."""
    got: dict[str, list[float]] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end and len(got.get("t", ())) < enough:
        try:
            msg = client.wait(
                lambda m: m["type"] == "hop", timeout=max(end - time.monotonic(), 0.05)
            )
        except ConsoleError:  # NO_MESSAGE: none in the time left
            break
        for key, values in msg.get("plot", {}).items():
            got.setdefault(key, []).extend(values)
    return got


def status_of(server: ConsoleServer) -> dict[str, Any]:
    """``GET /api/hop`` (the run's counters and the last report, for failure messages)."""
    status: dict[str, Any] = httpx.get(
        f"{server.base_url}/api/hop", params={"token": TOKEN}, timeout=5
    ).json()
    return status


def board(client: WsClient, name: str) -> dict[str, Any]:
    """The next telemetry of ``name``."""
    return client.board_state(lambda s: True, board=name)


def test_hop_start_plot_stop(console: ConsoleServer) -> None:
    status = httpx.get(f"{console.base_url}/api/hop", params={"token": TOKEN}, timeout=5).json()
    assert status["scenario"] == "boom" and status["mocap"] and not status["running"]
    operator, viewer = WsClient(console), WsClient(console)
    assert operator.request("take_control")["ok"]
    refused = viewer.request("hop_start", seconds=20)
    assert not refused["ok"] and refused["error"]["code"] == "NOT_OPERATOR"
    for bad in ({"seconds": 0.5}, {"speed_mps": 9.0}, {"hop_height_m": 0.5}):
        reply = operator.request("hop_start", **bad)
        assert not reply["ok"] and reply["error"]["code"] == "HOP_RUN", reply
        assert str(next(iter(bad.values()))) in reply["error"]["message"]
    reply = operator.request("hop_start", seconds="ten")
    assert not reply["ok"] and reply["error"]["field"] == "seconds"
    assert not board(operator, "Knee")["frame"]["armed"]  # nothing moved on a refusal

    started = operator.request("hop_start", seconds=30, timeout=20)
    assert started["ok"], started
    assert started["result"]["scenario"] == "boom"
    again = operator.request("hop_start", seconds=30)
    assert not again["ok"] and again["error"]["code"] == "HOP_RUNNING"
    samples = plot_samples(viewer, 5.0, enough=5)  # the viewer sees the plots too
    assert len(samples.get("t", [])) >= 5, str(status_of(console)["last_report"])
    assert all(len(samples[k]) == len(samples["t"]) for k in samples)
    assert all(0.2 < z < 1.2 for z in samples["com_z"]), samples["com_z"][:10]
    assert max(samples["grf_z"]) > 20.0  # the boom stands on the foot: weight on the ground
    assert all(math.isfinite(v) for col in samples.values() for v in col)

    assert not viewer.request("hop_stop")["ok"]
    stopped = operator.request("hop_stop", timeout=15)
    assert stopped["ok"], stopped
    assert stopped["result"]["stopped"] == ["Knee", "Hip"]
    report = stopped["result"]["report"]
    assert report["ended"].startswith("stopped by")
    assert report["mocap"]["fused"] > 0
    pushed = viewer.wait(lambda m: m["type"] == "hop_report", timeout=10)
    assert pushed["report"]["ticks"] == report["ticks"] > 0
    if "error" not in report:
        assert set(report) >= HOP_KEYS  # the panel's report is jimi hop's
    # Telemetry pushed before the STOPs were acknowledged may still be queued: wait (bounded)
    # for the boards' own word that they are disarmed, and then nothing may hold them.
    # (The console never holds the boards: the controller's process does.)
    knee, hip = (
        operator.board_state(lambda s: not s["frame"]["armed"], board=name, timeout=5.0)
        for name in ("Knee", "Hip")
    )
    seq = (knee["frame"]["values"]["last_cmd_seq"], hip["frame"]["values"]["last_cmd_seq"])
    time.sleep(0.5)
    later = (board(operator, "Knee"), board(operator, "Hip"))
    assert tuple(s["frame"]["values"]["last_cmd_seq"] for s in later) == seq
    assert "EMERGENCY_STOP" in later[0]["frame"]["faults"]
    again = operator.request("hop_start", seconds=30, timeout=20)
    assert again["ok"], again  # Start clears the latched STOP bit (and only that one)
    # STOP's reply and the second run's report race (each waits for the boards' STOP acks):
    # take both, in either order.
    operator.send_raw(json.dumps({"type": "stop", "board": None, "id": "stop-2"}))
    wanted = {"reply", "hop_report"}
    while wanted:
        msg = operator.wait(
            lambda m: m["type"] == "hop_report" or (m["type"] == "reply" and m["id"] == "stop-2"),
            timeout=10,
        )
        assert msg.get("ok", True), msg
        wanted.discard(msg["type"])


def test_viewer_stop_ends_a_hop_run(console: ConsoleServer) -> None:
    operator, viewer = WsClient(console), WsClient(console)
    assert operator.request("take_control")["ok"]
    assert operator.request("hop_start", seconds=30, timeout=20)["ok"]
    assert len(plot_samples(operator, 5.0, enough=1).get("t", [])) > 0, str(
        status_of(console)["last_report"]
    )
    host, port = status_of(console)["mocap"].split(":")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(b"not a mocap frame", (host, int(port)))  # counted, never fatal
    deadline = time.monotonic() + 5
    while (status_of(console)["run"] or {}).get("mocap_malformed", 0) < 1:
        assert time.monotonic() < deadline, status_of(console)
        time.sleep(0.05)
    # A second source of setpoints is refused while the run moves the leg; the run goes on.
    jog = operator.request("jog", lease=1, deadman=True, axes={"Knee": 0.5})
    assert not jog["ok"] and jog["error"]["code"] == "HOP_RUNNING", jog
    mode = operator.request("observer_mode", board="Hip", mode="torque", torque_nm=1)
    assert not mode["ok"] and mode["error"]["code"] == "HOP_RUNNING", mode
    assert status_of(console)["running"]
    assert len(plot_samples(operator, 5.0, enough=1).get("t", [])) > 0
    assert viewer.request("stop", board=None, timeout=5)["ok"]  # anyone may STOP
    pushed = operator.wait(lambda m: m["type"] == "hop_report", timeout=10)
    assert "STOP" in pushed["reason"]
    operator.board_state(lambda s: not s["frame"]["armed"], board="Knee")
    operator.board_state(lambda s: not s["frame"]["armed"], board="Hip")


def test_no_motion_capture_refuses(tmp_path: Path) -> None:
    with hop_console(tmp_path / "flash", mocap=False) as (server, _emu):
        status = httpx.get(f"{server.base_url}/api/hop", params={"token": TOKEN}, timeout=5)
        assert status.json()["mocap"] is None
        operator = WsClient(server)
        assert operator.request("take_control")["ok"]
        reply = operator.request("hop_start", seconds=5)
        assert not reply["ok"] and "no motion capture" in reply["error"]["message"]


def test_mocap_options_are_checked(tmp_path: Path) -> None:
    parser = build_parser()
    with pytest.raises(UsageError, match="the emulator brings its own"):
        args = parser.parse_args(["console", "--scenario", "boom", "--mocap", "127.0.0.1:9"])
        args.run(args)
    with pytest.raises(UsageError, match="HOST:PORT"):
        args = parser.parse_args(["console", "--boards", "127.0.0.1:9", "--mocap", "nine"])
        args.run(args)
    with pytest.raises(UsageError, match="must be different"):
        same = ["--mocap", "127.0.0.1:9", "--twin-mocap", "127.0.0.1:9"]
        args = parser.parse_args(["console", "--boards", "127.0.0.1:9", *same])
        args.run(args)
    bench = EmulatorServer("bench", host="127.0.0.1", port=0, flash_dir=tmp_path)
    try:
        with pytest.raises(ConsoleError, match="robot scenarios"):
            embed_mocap(bench)
    finally:
        bench.stop()
