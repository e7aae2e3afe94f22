"""The viser twin against the real JIMI stand emulator, the real console and headless Chromium.

The twin's pose is read back from viser's scene handles (server side, ``/api/twin``) and
compared with pinocchio's forward kinematics of the joint angles the emulator's MuJoCo plant
had when the boards stamped the frames the twin drew.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from backend.hyposea import HypoSeaParams, spring_torque
from backend.robot import JimiDynamics, Mount, Scenario, jimi_description
from backend.robot.foot_force import static_foot_force
from console.boards import BoardEndpoint
from console.errors import ConsoleError
from console.runtime import ConsoleSettings
from console.serve import ConsoleServer
from console.twin import Twin, TwinOptions
from console.twin_pose import TwinModel
from drivers.client import TelemetryFrame
from drivers.messages import Telemetry
from sim.emulator import Emulator
from sim.headless import arm_boards
from sim.jimi_sea_plant import JimiSeaPlant
from sim.server import EmulatorServer
from tests.browser import launch, needs_chromium
from tests.console_harness import TOKEN, WsClient


@contextmanager
def stand_console(flash: Path) -> Iterator[tuple[ConsoleServer, EmulatorServer]]:
    """JIMI on the test stand (Knee and Hip boards) and a console serving it."""
    with EmulatorServer(scenario="stand", host="127.0.0.1", port=0, flash_dir=flash) as emu:
        endpoints = tuple(BoardEndpoint(host, port) for _, host, port in emu.endpoints)
        settings = ConsoleSettings(endpoints, TOKEN, twin_mount="stand")
        with ConsoleServer(settings, port=0) as server:
            yield server, emu


def twin_state(server: ConsoleServer) -> dict[str, Any]:
    reply = httpx.get(f"{server.base_url}/api/twin", params={"token": TOKEN}, timeout=5)
    assert reply.status_code == 200, reply.text
    state: dict[str, Any] = reply.json()
    return state


def placement(link: dict[str, list[float]]) -> np.ndarray:
    """4x4 of a viser node (position, wxyz) relative to its parent."""
    w, x, y, z = link["wxyz"]
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = link["position"]
    return out


def viser_world_points(links: dict[str, Any], prefix: str, foot_m: tuple[float, ...]) -> np.ndarray:
    """World knee axis and foot centre as viser's scene tree composes them."""
    world_shank = (
        placement(links[f"{prefix}/body"])
        @ placement(links[f"{prefix}/thigh"])
        @ placement(links[f"{prefix}/shank"])
    )
    foot = world_shank @ np.array([*foot_m, 1.0])
    return np.concatenate([world_shank[:3, 3], foot[:3]])


class PlantSampler:
    """The emulator plant's (knee, hip) link angles against the clock telemetry is stamped
    with (``clock``, us; the host's by default), every ~2 ms."""

    def __init__(self, plant: JimiSeaPlant, clock: Callable[[], float] | None = None) -> None:
        self.plant = plant
        self._clock = clock or (lambda: time.monotonic_ns() / 1000.0)
        self.rows: list[tuple[float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            # The pose and its stamp are two reads with the emulator stepping in between: a
            # thread switch there (the interpreter's switch interval is 5 ms) would pair a
            # pose with a later time. A row is kept only when the clock moved at most a
            # millisecond across the read, stamped at its middle.
            before = self._clock()
            knee, hip = self.plant.joint_angles()
            after = self._clock()
            if after - before <= 1000.0:
                self.rows.append((0.5 * (before + after), knee, hip))
            self._stop.wait(0.002)

    def __enter__(self) -> PlantSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def wait_past(self, time_us: float, timeout_s: float = 5.0) -> None:
        """Sample until the plant has been seen after ``time_us`` (the thread may be late)."""
        deadline = time.monotonic() + timeout_s
        while not self.rows or self.rows[-1][0] <= time_us:
            assert time.monotonic() < deadline, "the plant sampler fell behind"
            time.sleep(0.01)

    def at(self, time_us: float) -> tuple[float, float]:
        """(hip, knee) interpolated at ``time_us`` (the boards' clock is the host's)."""
        rows = np.asarray(self.rows)
        assert rows[0, 0] <= time_us <= rows[-1, 0], "frame outside the sampled span"
        return float(np.interp(time_us, rows[:, 0], rows[:, 2])), float(
            np.interp(time_us, rows[:, 0], rows[:, 1])
        )


def test_static_foot_force_matches_the_mujoco_contact() -> None:
    """Spring torques through the foot Jacobian give the plate's force on the foot (stand).

    The leg's own weight and the springs nearly cancel at the joints (about 10 Nm each);
    the few newtons left are what the plate carries, so a wrong sign or Jacobian column
    would miss by tens of newtons.
    """
    emulator = Emulator("stand")
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    arm_boards(emulator, "hold")  # the firmware's PID holds the leg with its foot on the plate
    p = HypoSeaParams()
    dyn = JimiDynamics(scenario=Scenario(Mount.FREE))
    data = dyn.create_data()
    peak = 0.0
    for step in range(1, 401):
        emulator.step()
        if step % 50:
            continue
        knee_e, hip_e = plant.deflections()
        tau = [
            spring_torque(q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)
            for q_e in (hip_e, knee_e)
        ]
        knee, hip = plant.joint_angles()
        body = plant.body_pose()
        force = static_foot_force(dyn, data, (body.x_m, body.z_m, 0.0, hip, knee), tau)
        contact = plant.foot_contact_force_world()
        peak = max(peak, float(contact[2]))
        assert force == pytest.approx(contact, abs=0.3), step
    assert peak > 2.0  # the plate really carried the foot


def frame(board: str, **values: int) -> TelemetryFrame:
    """A telemetry frame as a board would send it (unset fields zero)."""
    fields_ = {f.name: 0 for f in dataclasses.fields(Telemetry)}
    fields_.update(values, temp_c=25.0)
    return TelemetryFrame(board, 1, 1_000, 1_100, Telemetry(**fields_))


def test_pose_from_the_boards_only() -> None:
    knee = frame("Knee", twin_pos=140_000, position=2_320_000, target_pos=2_337_000)
    hip = frame("Hip", twin_pos=-60_000, position=-1_020_000, target_pos=-1_020_000)
    boom = TwinModel(Mount.BOOM).state(knee, hip)
    assert (boom.measured.hip_rad, boom.measured.knee_rad) == (-0.6, 1.4)
    # The ghost: the rotor's 17,000-count lead is 0.01 rad at the link (N = 17).
    assert boom.commanded.knee_rad == pytest.approx(1.41, abs=1e-12)
    assert boom.commanded.hip_rad == -0.6
    # On the boom the foot is stood on the floor; on the stand the body is the clamp.
    assert boom.world_p_foot[2] == pytest.approx(jimi_description().foot_radius_m)
    stand = TwinModel(Mount.STAND).state(knee, hip)
    clamp = Scenario(Mount.STAND).clamp_height_m(jimi_description())
    assert stand.body.z_m == pytest.approx(clamp)
    with pytest.raises(ConsoleError, match="Knee and Hip"):
        TwinModel(Mount.BOOM).state(hip, knee)


def test_a_bad_frame_never_ends_the_twin() -> None:
    knee = frame("Knee", twin_pos=140_000)
    good = frame("Hip", twin_pos=-60_000)
    wrong = dataclasses.replace(frame("Bench", twin_pos=-60_000), seq=2)
    frames = [(knee, wrong)]
    with Twin(lambda: frames[-1], TwinOptions(mount=Mount.STAND)) as twin:
        deadline = time.monotonic() + 5
        while twin.errors == 0:
            assert time.monotonic() < deadline, "the bad frame was never tried"
            time.sleep(0.01)
        assert twin.updates == 0
        frames.append((knee, good))
        while twin.updates == 0:
            assert time.monotonic() < deadline, "the twin stopped after a bad frame"
            time.sleep(0.01)
        state, links = twin.snapshot()
        assert state is not None and state.measured.hip_rad == -0.6
        assert links["jimi/thigh"]["wxyz"] == pytest.approx([math.cos(-0.3), 0, math.sin(-0.3), 0])
    with pytest.raises(ConsoleError, match="rate_hz"):
        TwinOptions(rate_hz=0)


def test_unwatched_the_twin_moves_twice_a_second_and_a_reader_sees_the_newest() -> None:
    knee = frame("Knee", twin_pos=140_000)
    hip = frame("Hip", twin_pos=-60_000)
    seq = itertools.count(1)
    # Every read of the source is a newer pair of frames, as from boards at 2 kHz.
    source = lambda: (knee, dataclasses.replace(hip, seq=next(seq)))  # noqa: E731
    with Twin(source, TwinOptions(mount=Mount.STAND)) as twin:
        assert twin.viewers == 0
        time.sleep(2.1)
        # No browser: the thread moves the scene at the idle rate (2 Hz), not at 60 Hz.
        assert 2 <= twin.updates <= 6, twin.updates
        before = twin.updates
        state, links = twin.snapshot()
        # A reader brings the scene to the newest frames first and reads that back.
        assert twin.updates >= before + 1
        assert state is not None and state.measured.hip_rad == pytest.approx(-0.6)
        assert links["jimi/thigh"]["wxyz"] == pytest.approx([math.cos(-0.3), 0, math.sin(-0.3), 0])
    with pytest.raises(ConsoleError, match=r"idle_rate_hz must be in \[0.1, 240\]"):
        TwinOptions(idle_rate_hz=0)
    TwinOptions(rate_hz=1)  # the idle rate is then the rate


@needs_chromium
async def test_twin_follows_the_emulator(tmp_path: Path, artifacts: Path) -> None:
    from playwright.async_api import async_playwright, expect

    stand = JimiDynamics(scenario=Scenario(Mount.STAND))
    data = stand.create_data()
    foot_m = stand.description.foot_center_m

    def truth(hip: float, knee: float) -> np.ndarray:
        """World knee axis and foot centre by pinocchio on the stand (body clamped)."""
        q = np.array([hip, knee])
        import pinocchio as pin

        pin.framesForwardKinematics(stand.model, data, q)
        knee_axis = data.oMf[stand.model.getFrameId("shank")].translation
        return np.concatenate([np.array(knee_axis), stand.world_p_foot(data, q)])

    with stand_console(tmp_path / "flash") as (server, emu):
        plant = emu.emulator.plant
        assert isinstance(plant, JimiSeaPlant)
        # Telemetry is stamped with the deadline of the step that sampled it: the plant's
        # pose is read against the same clock, not the host's (they part while it is late).
        clock = lambda: emu.sample_time_us  # noqa: E731
        deadline = time.monotonic() + 5
        while twin_state(server)["updates"] < 5:
            assert time.monotonic() < deadline, "the twin never drew a frame"
            time.sleep(0.05)
        # Frames read before a board said its name carry its address: skipped, not errors.
        assert twin_state(server)["errors"] == 0

        # Not armed, the preloaded leg creeps: the drawing is the plant's pose at the drawn
        # frame's time, to a millimetre (the frame's stamp against the sampler's clock).
        with PlantSampler(plant, clock) as still:
            time.sleep(0.1)
            state = twin_state(server)
            still.wait_past(state["board_time_us"] + 1000)
        stamp = state["board_time_us"]
        hip, knee = still.at(stamp)
        drawn = viser_world_points(state["links"], "jimi", foot_m)
        # To a millimetre plus what the creeping leg moves in a millisecond either side of the
        # stamp (a step's sampling instant against its deadline, the sampler's own reads).
        creep = float(
            np.max(np.abs(truth(*still.at(stamp + 1000)) - truth(*still.at(stamp - 1000))))
        )
        assert drawn == pytest.approx(truth(hip, knee), abs=1e-3 + creep / 2)
        ghost = viser_world_points(state["links"], "ghost", foot_m)
        assert ghost == pytest.approx(drawn, abs=2e-3)  # not armed: the target is where it is

        async with async_playwright() as pw:
            browser = await launch(pw)
            page = await browser.new_page(viewport={"width": 1200, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda err: errors.append(str(err)))
            await page.goto(server.url)
            await expect(page.locator("#twin")).to_be_visible(timeout=10_000)
            # viser's own panel says so once its websocket, relayed by the console, is up.
            frame = page.frame_locator("#twin-frame")
            await expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=20_000)
            # Keys pressed inside the twin's frame reach the page (Space and Esc are STOP).
            await page.evaluate(
                "window.seenKeys = [];"
                "document.addEventListener('keydown', (e) => window.seenKeys.push(e.key))"
            )
            await frame.locator("body").press("F9")
            assert "F9" in await page.evaluate("window.seenKeys")
            # On its own (same route, the cookie from the first visit): the screenshot is
            # taken there, as software WebGL draws a scrolled-in frame far slower.
            await page.goto(f"{server.base_url}/twin/")
            await expect(page.get_by_text("Connected", exact=True)).to_be_visible(timeout=20_000)
            # The scene tree lists the last node once viser has replayed the whole scene.
            await expect(page.get_by_text("/trail", exact=True)).to_be_visible(timeout=30_000)
            # Watched, the scene moves at its full rate (60 Hz; unwatched 2 Hz), on its own.
            shown = twin_state(server)
            assert shown["viewers"] >= 1, shown["viewers"]
            await page.wait_for_timeout(1000)
            moved = twin_state(server)["updates"] - shown["updates"]
            assert moved > 10, moved
            await page.wait_for_timeout(1000)
            await page.screenshot(path=str(artifacts / "twin.png"), timeout=60_000)

            assert not errors, errors
            await browser.close()

        # The leg moves (hip sine bounce); the scene state is read back while it does.
        op = WsClient(server)
        try:
            assert op.request("take_control")["ok"] and op.request("move", board="Hip")["ok"]
            armed = op.board_state(lambda b: b["frame"]["armed"], board="Hip", timeout=10)
            here = armed["frame"]["values"]["position"]
            sine = op.request("command", board="Hip", mode="SINE_BOUNCE", position=here)
            assert sine["ok"], sine
            samples = []
            with PlantSampler(plant, clock) as sampler:
                time.sleep(0.1)
                for _ in range(30):
                    samples.append(twin_state(server))
                    time.sleep(0.04)
                sampler.wait_past(max(s["board_time_us"] for s in samples))
        finally:
            op.close()

        hips, worst = [], 0.0
        for s in samples:
            hip, knee = sampler.at(s["board_time_us"])
            hips.append(hip)
            drawn = viser_world_points(s["links"], "jimi", foot_m)
            worst = max(worst, float(np.max(np.abs(drawn - truth(hip, knee)))))
            # The drawn angles are the plant's at the frame's time, within the emulator's
            # step-timing jitter (0.74 rad/s peak for 10 ms).
            thigh_angle = 2 * math.atan2(
                s["links"]["jimi/thigh"]["wxyz"][2], s["links"]["jimi/thigh"]["wxyz"][0]
            )
            assert thigh_angle == pytest.approx(hip, abs=0.008)
        print(f"twin vs plant: worst world point error {worst * 1e3:.2f} mm over {len(samples)}")
        assert max(hips) - min(hips) > 0.05  # the leg really moved while sampled
        assert worst < 0.005
        assert len({s["board_time_us"] for s in samples}) > 20  # live, not one frame


def test_twin_refuses_without_the_token(tmp_path: Path) -> None:
    with stand_console(tmp_path / "flash") as (server, _emu):
        base = server.base_url
        assert httpx.get(f"{base}/twin/", timeout=5).status_code == 401
        assert httpx.get(f"{base}/api/twin", timeout=5).status_code == 401
        page = httpx.get(f"{base}/twin/", params={"token": TOKEN}, timeout=5)
        assert page.status_code == 200 and "<html" in page.text[:200].lower()
        ws_url = f"ws://{server.host}:{server.port}/twin"
        protocol = [f"viser-v{viser.__version__}"]
        for url, origin, code in (
            (ws_url, None, 4401),
            (f"{ws_url}?token=wrong", None, 4401),
            (f"{ws_url}?token={TOKEN}", "http://elsewhere.example", 4403),
        ):
            headers = {"Origin": origin} if origin else None
            with connect(
                url, subprotocols=protocol, additional_headers=headers, proxy=None, open_timeout=5
            ) as ws:
                # Accepted first (so the browser learns why), then closed with the reason.
                with pytest.raises(ConnectionClosed) as closed:
                    ws.recv(timeout=5)
                assert closed.value.rcvd is not None and closed.value.rcvd.code == code
        # With the token the relay reaches viser: its first message is binary msgpack.
        with connect(
            f"{ws_url}?token={TOKEN}", subprotocols=protocol, proxy=None, open_timeout=5
        ) as ws:
            assert isinstance(ws.recv(timeout=5), bytes)


def test_no_twin_on_the_bench(tmp_path: Path) -> None:
    from tests.console_harness import running_console

    with running_console(tmp_path / "flash") as (server, _emu):
        reply = httpx.get(f"{server.base_url}/api/twin", params={"token": TOKEN}, timeout=5)
        assert reply.status_code == 404 and reply.json()["error"]["code"] == "NO_TWIN"
