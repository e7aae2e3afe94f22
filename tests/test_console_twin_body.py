"""The 3D twin's body pose comes from motion capture (the plant's pose, as the emulated
cameras see it), not from the upright guess: compared numerically through viser's scene
state, on the free robot at rest in its cradle and after it has fallen over.
"""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from backend.balance.state import MocapSample
from backend.robot import Mount, Scenario, jimi_description
from console.boards import BoardEndpoint
from console.hop_panel_mocap import embed_mocap
from console.hop_setup import hop_params
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from console.twin_body import MocapBody
from console.twin_pose import BodyPose, TwinModel
from sim.mocap import encode_mocap
from sim.server import EmulatorServer
from tests.console_harness import TOKEN, WsClient
from tests.test_console_twin import frame


def _wait(condition: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_the_newest_capture_wins_and_garbage_is_counted() -> None:
    body = MocapBody(("127.0.0.1", 0))
    body.start()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(encode_mocap(1, MocapSample(2.0, 0.1, 0.5, 0.2)), body.address)
            _wait(lambda: body.received == 1)
            tx.sendto(encode_mocap(2, MocapSample(1.0, 9.0, 9.0, 9.0)), body.address)  # late
            tx.sendto(b"JMOC and then some", body.address)
            _wait(lambda: body.late == 1 and body.malformed == 1)
            latest = body.latest()
            assert latest is not None and latest.capture_time_us == 2_000_000
            assert (latest.pose.x_m, latest.pose.z_m, latest.pose.pitch_rad) == (0.1, 0.5, 0.2)
            tx.sendto(encode_mocap(3, MocapSample(3.0, 0.2, 0.4, -0.1)), body.address)
            _wait(lambda: body.received == 3)
            latest = body.latest()
            assert latest is not None and latest.pose.pitch_rad == -0.1
    finally:
        body.stop()


def test_a_measured_body_replaces_the_guess_except_on_the_stand() -> None:
    knee = frame("Knee", twin_pos=140_000, position=2_320_000, target_pos=2_337_000)
    hip = frame("Hip", twin_pos=-60_000, position=-1_020_000, target_pos=-1_020_000)
    seen = BodyPose(0.05, 0.7, -0.3)
    boom = TwinModel(Mount.BOOM).state(knee, hip, seen)
    assert boom.body == seen and boom.commanded_body == seen and boom.body_source == "mocap"
    # The foot follows the body: no longer stood on the floor.
    guessed = TwinModel(Mount.BOOM).state(knee, hip)
    assert guessed.body_source == "guess" and guessed.body.pitch_rad == 0.0
    assert boom.world_p_foot[2] != pytest.approx(guessed.world_p_foot[2], abs=0.05)
    stand = TwinModel(Mount.STAND).state(knee, hip, seen)
    clamp = Scenario(Mount.STAND).clamp_height_m(jimi_description())
    assert stand.body_source == "clamp" and stand.body.z_m == pytest.approx(clamp)


def _scene_body(server: ConsoleServer) -> tuple[float, float, float, str]:
    """(x, z, pitch) of viser's ``/jimi/body`` node, and where the twin took it from."""
    reply = httpx.get(f"{server.base_url}/api/twin", params={"token": TOKEN}, timeout=5)
    assert reply.status_code == 200, reply.text
    twin = reply.json()
    if "body" not in twin:
        return math.nan, math.nan, math.nan, "none"
    node = twin["links"]["jimi/body"]
    w, _x, y, _z = node["wxyz"]
    x, _y, z = node["position"]
    return x, z, 2 * math.atan2(y, w), twin["body"]["source"]


def test_twin_draws_the_body_where_the_plant_has_it(tmp_path: Path) -> None:
    emu = EmulatorServer("jimi", host="127.0.0.1", port=0, params=hop_params(), flash_dir=tmp_path)
    embedded = embed_mocap(emu)
    plant = emu.emulator.plant
    try:
        with emu:
            endpoints = tuple(BoardEndpoint(host, port) for _, host, port in emu.endpoints)
            settings = ConsoleSettings(
                endpoints, TOKEN, twin_mount="free", twin_mocap=embedded.twin_address
            )
            with ConsoleServer(settings, port=0) as server:
                _wait(lambda: _scene_body(server)[3] == "mocap", 10.0)
                # At rest in the cradle: a little behind the foot and leaning back, which
                # the upright guess (x 0, pitch 0) would not show.
                truth = plant.body_pose()
                assert truth.x_m < -0.004 and truth.pitch_rad < -0.01, truth
                x, z, pitch, _ = _scene_body(server)
                # Within the cameras' noise (0.5 mm, 2 mrad standard deviation).
                assert x == pytest.approx(truth.x_m, abs=2e-3)
                assert z == pytest.approx(truth.z_m, abs=2e-3)
                assert pitch == pytest.approx(truth.pitch_rad, abs=8e-3)

                # Armed, the cradle lets go and the unbalanced robot falls over.
                op = WsClient(server)
                try:
                    assert op.request("take_control")["ok"]
                    for board in ("Knee", "Hip"):
                        assert op.request("move", board=board)["ok"]
                    _wait(lambda: abs(plant.body_pose().pitch_rad) > 1.0, 10.0)
                    time.sleep(1.0)  # until it lies still
                    x, z, pitch, source = _scene_body(server)
                    truth = plant.body_pose()
                finally:
                    op.close()
                assert source == "mocap"
                assert pitch == pytest.approx(truth.pitch_rad, abs=0.03)
                assert x == pytest.approx(truth.x_m, abs=0.01)
                assert z == pytest.approx(truth.z_m, abs=0.01)
    finally:
        embedded.close()
