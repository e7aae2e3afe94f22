"""The robot scenarios headless (run_sim, bench_sim) and on the wire (EmulatorServer over UDP)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from drivers.messages import COUNTS_PER_RAD, BoardInfo, MsgType, Packet, Request
from drivers.protocol import decode, encode
from sim.errors import ScenarioError, SimError
from sim.headless import bench_sim, run_sim
from sim.server import EmulatorServer


def _ask_info(board: tuple[str, int], request_id: int) -> BoardInfo:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(1.0)
        sock.sendto(
            encode(Packet(0, request_id, 0, Request(MsgType.INFO_REQUEST, request_id))), board
        )
        while True:  # telemetry may arrive first once subscribed; look for the answer
            data, _ = sock.recvfrom(65536)
            message = decode(data, from_board=True).message
            if isinstance(message, BoardInfo):
                return message


@pytest.mark.parametrize("scenario", ["jimi", "stand"])
def test_the_robot_scenarios_answer_as_knee_and_hip_over_udp(scenario: str, tmp_path: Path) -> None:
    with EmulatorServer(scenario, port=0, flash_dir=tmp_path) as server:
        endpoints = server.endpoints
        assert [name for name, _, _ in endpoints] == ["Knee", "Hip"]
        for k, (name, host, port) in enumerate(endpoints):
            info = _ask_info((host, port), k + 1)
            assert info == BoardInfo(k + 1, name, 1, COUNTS_PER_RAD)
        assert server.running and server.stats().loop_errors == 0


def _free_port_pair() -> int:
    for _ in range(20):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = int(probe.getsockname()[1])
        if port >= 65535:
            continue
        try:
            with (
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a,
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b,
            ):
                a.bind(("127.0.0.1", port))
                b.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
    pytest.skip("no two consecutive free UDP ports")


def test_knee_listens_on_the_port_and_hip_on_the_next(tmp_path: Path) -> None:
    port = _free_port_pair()
    with EmulatorServer("jimi", port=port, flash_dir=tmp_path) as server:
        assert server.endpoints == [("Knee", "127.0.0.1", port), ("Hip", "127.0.0.1", port + 1)]
        assert _ask_info(("127.0.0.1", port + 1), 7).name == "Hip"
    with pytest.raises(SimError, match="65535"):
        EmulatorServer("jimi", port=65535, flash_dir=tmp_path)


def test_run_sim_reports_speed_forces_drift_and_health() -> None:
    report = run_sim("stand", 1.0, mode="sine")
    json.dumps(report)  # plain data
    assert report["steps"] == 2000 and report["physics_hz"] == 2000.0
    assert report["realtime_factor"] > 1.0 and report["step_us"] > 0.0
    assert report["blew_up"] is False and report["warnings"] == {}
    grf = report["grf"]
    assert 0.0 < grf["mean_n"] <= grf["peak_n"] < 200.0  # the sine presses the foot down
    assert report["final"]["faults"] == {"Knee": 0, "Hip": 0}
    drift = report["energy_drift"]
    assert drift["exchanged_j"] > 0.5
    assert abs(drift["drift_j"]) < 0.05 * drift["exchanged_j"]
    assert drift["relative"] < 0.05


def test_run_sim_on_the_free_robot_carries_its_weight_at_first() -> None:
    report = run_sim("jimi", 0.2, mode="hold")
    weight = 8.3 * 9.81
    assert 0.7 * weight < report["grf"]["mean_n"] < 1.3 * weight
    assert report["blew_up"] is False


def test_run_sim_refuses_what_it_cannot_run() -> None:
    with pytest.raises(ScenarioError, match="robot scenarios"):
        run_sim("bench", 1.0)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        run_sim("moon", 1.0)
    with pytest.raises(ScenarioError, match="mode"):
        run_sim("stand", 1.0, mode="dance")  # type: ignore[arg-type]
    with pytest.raises(ScenarioError, match="seconds"):
        run_sim("stand", -1.0)


def test_bench_sim_has_exactly_the_documented_keys() -> None:
    report = bench_sim(seconds=0.5)
    assert set(report) == {"realtime_factor", "physics_hz", "pinocchio_us"}
    assert set(report["pinocchio_us"]) == {"p50", "p99"}
    assert report["physics_hz"] == 2000.0
    assert report["realtime_factor"] > 1.0
    assert 0.0 < report["pinocchio_us"]["p50"] <= report["pinocchio_us"]["p99"]
