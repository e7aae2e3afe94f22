"""The console's HypoSEA observer against a real uvicorn and the real emulator (loopback).

Estimates and power terms in the telemetry, the balance closing with the emulator's truth in
SINE_BOUNCE, parameter writes (refused naming the field, operator only) and the panel's Mode.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from dataclasses import fields, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest

from backend.observer import ObserverParams, PowerTerms
from console.observer import ESTIMATE_LABELS, BoardPeriod, ObserverStage, emulator_truth
from console.serve import ConsoleServer
from drivers.client import TelemetryFrame
from drivers.messages import BoardConfig, Telemetry
from sim.emulator import Emulator
from sim.server import EmulatorServer
from tests.console_harness import TOKEN, WsClient, real_time_kept, running_console

#: A watchdog long enough that a loaded test machine does not disarm the board mid-run.
CONFIG = {f.name: getattr(BoardConfig(), f.name) for f in fields(BoardConfig)} | {
    "watchdog_ms": 1000
}


@pytest.fixture
def console(tmp_path: Path) -> Iterator[tuple[ConsoleServer, EmulatorServer]]:
    with running_console(tmp_path / "flash") as running:
        yield running


@pytest.fixture
def server(console: tuple[ConsoleServer, EmulatorServer]) -> ConsoleServer:
    return console[0]


@pytest.fixture
def op(server: ConsoleServer) -> Iterator[WsClient]:
    client = WsClient(server)
    assert client.request("take_control")["ok"]
    assert client.request("write_config", board="Bench", config=CONFIG)["ok"]
    yield client
    client.close()


def observed(client: WsClient) -> dict[str, Any]:
    """The next telemetry of Bench that carries an estimate and power terms."""
    state = client.board_state(lambda b: b["observer"]["power"] is not None)
    observer: dict[str, Any] = state["observer"]
    return observer


def balance(client: WsClient, seconds: float) -> tuple[float, float]:
    """(sum |Total| / sum |P_s|, mean |P_s| [W]) over the page-rate samples of ``seconds``."""
    total = supply = 0.0
    samples = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        power = observed(client)["power"]
        total += abs(power["total"])
        supply += abs(power["p_s"])
        samples += 1
    assert samples > 10 * seconds, samples  # the page rate is 25 Hz
    return total / supply, supply / samples


def test_estimates_and_power_terms_arrive_with_every_field(server: ConsoleServer) -> None:
    ws = WsClient(server)
    try:
        obs = observed(ws)
        est = obs["estimate"]
        assert set(est) == {e.key for e in ESTIMATE_LABELS} | {"time_s", "settled"}
        assert len(ESTIMATE_LABELS) == 15 and all(
            isinstance(est[e.key], float) for e in ESTIMATE_LABELS
        )
        assert 20 < est["v_s"] < 30  # the bench supply, 25.6 V
        assert set(obs["power"]) == {f.name for f in fields(PowerTerms)}
        assert len(obs["power"]) == 13 + 4 + 1 and obs["fault"] is None
        reply = ws.request("observer_params", board="Bench")
        assert reply["ok"] and reply["result"]["params"] == ObserverParams().as_dict()
        assert reply["result"]["truth"]["r_m"] == 1.2  # the bench emulator's winding
    finally:
        ws.close()
    with httpx.Client(base_url=server.base_url, params={"token": TOKEN}, timeout=5) as http:
        # Enough frames to count on (polled: a loaded machine just takes longer).
        deadline = time.monotonic() + 10.0
        while True:
            flows = {f["name"]: f for f in http.get("/api/flows").json()["flows"]}
            if flows["Bench.telemetry"]["runs"] > 100 or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        # Inline on every frame (not at the page's 25 Hz): as many runs as frames pushed,
        # counted rather than timed, so a loaded machine does not change the answer.
        frames, runs = flows["Bench.telemetry"]["runs"], flows["Bench.observer"]["runs"]
        assert frames > 100 and frames - 2 <= runs <= frames, (frames, runs)
        assert flows["Bench.observer"]["errors"] == 0
        assert flows["Bench.observer"]["trigger"] == "on(Bench.telemetry)"
        assert flows["Bench.power"]["kind"] == "lazy" and flows["Bench.power"]["runs"] > 0
        assert flows["Bench.observer_params"]["kind"] == "source"
        schema = http.get("/api/schema").json()["observer"]
        assert [p["key"] for p in schema["params"]] == list(ObserverParams().as_dict())


def timed_balance(
    client: WsClient, emu: EmulatorServer, seconds: float
) -> tuple[float, float, str]:
    """``balance`` over ``seconds``, and how well the emulator kept real time meanwhile
    (for the failure message only: the observer runs on board time, which the emulator
    keeps one period per frame even when its host falls behind)."""
    before = emu.stats()
    error, mean_p_s = balance(client, seconds)
    return error, mean_p_s, real_time_kept(before, emu.stats()) or "kept real time"


def test_balance_closes_with_the_emulator_truth(
    op: WsClient, console: tuple[ConsoleServer, EmulatorServer]
) -> None:
    emu = console[1]
    assert op.request("use_emulator_truth", board="Bench")["ok"]
    assert op.request("move", board="Bench")["ok"]
    sent = op.request("observer_mode", board="Bench", mode="sine_bounce")
    assert sent["ok"] and sent["result"]["mode"] == "SINE_BOUNCE", sent
    op.board_state(lambda b: b["frame"]["mode"] == "SINE_BOUNCE")
    time.sleep(1.0)  # the filter settles, the sine is under way
    truth_error, mean_p_s, emulator = timed_balance(op, emu, 2.0)
    # docs/power-balance.md: 1.6 % at 2 kHz over every frame; page-rate samples are noisier.
    assert mean_p_s > 0.05, (mean_p_s, emulator)  # it moves: about 0.3 W at 2 rad, 1 Hz
    assert truth_error < 0.10, (truth_error, emulator)
    # The panel's defaults (R_m 2.64 ohm for the true 1.2, K_e a third) do not close it.
    assert op.request("write_observer_params", board="Bench", params=ObserverParams().as_dict())[
        "ok"
    ]
    time.sleep(0.3)
    default_error, _ = balance(op, 1.0)
    assert default_error > 2 * truth_error, (default_error, truth_error)
    assert op.board_state(lambda b: True)["frame"]["faults"] == []


def test_bad_observer_parameters_are_refused_naming_the_field(op: WsClient) -> None:
    before = op.request("observer_params", board="Bench")["result"]["params"]
    cases: list[tuple[dict[str, Any], str, str]] = [
        ({"r_m": -1.0}, "r_m", "BAD_PARAM"),
        ({"k_t": 0.2, "k_e": 0}, "k_e", "BAD_PARAM"),  # one bad value: the good one is not kept
        ({"l_m": "3 mH"}, "l_m", "BAD_PARAM"),
        ({"q_lmin": 1.0}, "q_lmin", "BAD_PARAM"),  # above q_lmax
        ({"deflection_offset": 1.5}, "deflection_offset", "BAD_PARAM"),
        ({"spring_k": 1.0}, "spring_k", "UNKNOWN_PARAM"),
    ]
    for params, field, code in cases:
        reply = op.request("write_observer_params", board="Bench", params=params)
        assert not reply["ok"], params
        assert (reply["error"]["code"], reply["error"]["field"]) == (code, field), reply
        assert field in reply["error"]["message"]
    not_an_object = op.request("write_observer_params", board="Bench", params=[1, 2])
    assert not_an_object["error"]["field"] == "params"
    assert op.request("observer_params", board="Bench")["result"]["params"] == before
    good = op.request("write_observer_params", board="Bench", params={"r_m": 1.5})
    assert good["ok"] and good["result"]["params"] == {**before, "r_m": 1.5}


def test_a_viewer_cannot_change_the_observer(server: ConsoleServer, op: WsClient) -> None:
    viewer = WsClient(server)
    try:
        before = viewer.request("observer_params", board="Bench")
        assert before["ok"]
        for kind, extra in (
            ("write_observer_params", {"params": {"r_m": 1.0}}),
            ("use_emulator_truth", {}),
            ("observer_mode", {"mode": "hold"}),
        ):
            reply = viewer.request(kind, board="Bench", **extra)
            assert reply["error"]["code"] == "NOT_OPERATOR", (kind, reply)
        after = viewer.request("observer_params", board="Bench")
        assert after["result"]["params"] == before["result"]["params"]
        # The operator's change reaches every page.
        assert op.request("write_observer_params", board="Bench", params={"b_l": 0.02})["ok"]
        pushed = viewer.wait(lambda m: m["type"] == "observer_params")
        assert pushed["params"]["b_l"] == 0.02
    finally:
        viewer.close()


def test_panel_modes(op: WsClient) -> None:
    assert op.request("observer_mode", board="Bench", mode="hold")["error"]["code"] == "NOT_ARMED"
    assert op.request("move", board="Bench")["ok"]
    joystick = op.request("observer_mode", board="Bench", mode="joystick")
    assert joystick["ok"] and joystick["result"]["mode"] == "JOYSTICK", joystick
    unknown = op.request("observer_mode", board="Bench", mode="dance")
    assert unknown["error"]["field"] == "mode"
    too_much = op.request("observer_mode", board="Bench", mode="torque", torque_nm=500.0)
    assert (too_much["error"]["code"], too_much["error"]["field"]) == ("OUT_OF_RANGE", "torque_nm")
    # Torque: the spring is held at the deflection of 2 Nm while the link swings to where
    # gravity balances it (sin q_l = 2 / (m_l g l_l), about 0.33 rad on the bench).
    assert op.request("use_emulator_truth", board="Bench")["ok"]
    torque = op.request("observer_mode", board="Bench", mode="torque", torque_nm=2.0)
    assert torque["ok"] and torque["result"]["mode"] == "POSITION", torque
    assert 0 < torque["result"]["q_e"] < 0.5  # the inverse of the spring curve
    time.sleep(2.0)  # the link's swing settles (it has little damping)
    samples = [op.board_state(lambda b: True)["observer"]["estimate"]["t_e"] for _ in range(30)]
    held = samples[5:]  # the first few were queued before the sleep ended
    assert sum(held) / len(held) == pytest.approx(2.0, rel=0.2), held
    by_deflection = op.request("observer_mode", board="Bench", mode="torque", q_e=0.01)
    assert by_deflection["ok"] and by_deflection["result"]["torque_nm"] > 0
    hold = op.request("observer_mode", board="Bench", mode="hold")
    assert hold["ok"] and hold["result"]["mode"] == "POSITION"
    # Hold ends the servo: the target stays where hold put it.
    op.board_state(lambda b: b["frame"]["values"]["req_targ_pos"] == hold["result"]["position"])
    time.sleep(0.1)
    assert (
        op.board_state(lambda b: True)["frame"]["values"]["req_targ_pos"]
        == hold["result"]["position"]
    )


def frame(seq: int, time_us: int, position: int = 0) -> TelemetryFrame:
    telemetry = replace(Telemetry(*([0] * 6), 25.0, *([0] * 17)), position=position)
    return TelemetryFrame("Bench", seq, time_us, time_us, telemetry)


def test_the_observer_flow_counts_periods_by_sequence_number() -> None:
    stage, params = ObserverStage(), ObserverParams()
    assert stage(frame(1, 1_000), params).time_s == 0.0
    for k in range(2, 501):
        est = stage(frame(k, 1_000 * k), params)
    assert est.time_s == pytest.approx(0.499)
    assert stage(frame(500, 500_000), params) is est  # a duplicate feeds nothing
    lost = stage(frame(503, 503_000), params)  # two frames lost: three periods
    assert lost.time_s == pytest.approx(est.time_s + 0.003)
    # Stamped 20 ms late (a burst): the filter still steps by about one period.
    late = stage(frame(504, 524_000), params)
    assert 0.001 < late.time_s - lost.time_s < 0.0011
    # A new belief (a new value of the params source) starts a fresh filter.
    assert stage(frame(505, 525_000), params.with_changes(r_m=1.2)).time_s == 0.0


def test_a_jump_of_the_board_clock_does_not_stretch_the_period() -> None:
    """The emulator resyncs after falling 50 ms behind (its clock jumps, its physics does
    not): the frames after the jump still step by one period, not by a mean that holds the
    jump for the next 512 frames."""
    stage, params = ObserverStage(), ObserverParams()
    for k in range(1, 601):
        est = stage(frame(k, 500 * k), params)  # 2 kHz
    jumped = stage(frame(601, 500 * 601 + 60_000), params)
    assert jumped.time_s - est.time_s == pytest.approx(0.0005)
    est = jumped
    for k in range(602, 700):
        before, est = est, stage(frame(k, 500 * k + 60_000), params)
        assert est.time_s - before.time_s == pytest.approx(0.0005), k


def bursty_stamps(cycles: int) -> list[tuple[int, int]]:
    """(seq, board time [us]) of a 2 kHz emulator on a loaded host: it stalls 15 ms, then
    runs the 30 steps it owes 10 us apart, stamping each with the host's clock."""
    return [(30 * k + i + 1, 15_000 * k + 10 * i) for k in range(cycles) for i in range(30)]


def test_bursty_stamps_keep_the_measured_period() -> None:
    """A median of per-frame advances read these as 0.01 ms (power spikes of hundreds of
    watts on a loaded machine); the long baseline stays at the 0.5 ms the stamps average."""
    period = BoardPeriod()
    read = [period.update(seq, t) for seq, t in bursty_stamps(300)]
    # Within a 15 ms stall of the baseline: 3 % after 0.5 s, 1 % once it spans 2 s.
    assert all(abs(p - 0.0005) < 0.0005 * 0.03 for p in read[1100:]), min(read[1100:])
    assert all(abs(p - 0.0005) < 0.0005 * 0.01 for p in read[4200:]), min(read[4200:])
    # A jump of the clock (a resync): the period in use stays while a new one is measured.
    seq, t = bursty_stamps(300)[-1]
    after = [period.update(seq + k, t + 60_000 + 500 * k) for k in range(1, 200)]
    assert all(abs(p - 0.0005) < 0.0005 * 0.01 for p in after)


def test_the_configured_period_is_used_while_the_board_clock_agrees() -> None:
    params = ObserverParams()
    configured = ObserverStage(configured_period_s=lambda: 0.0005)
    estimates = [configured(frame(seq, t), params) for seq, t in bursty_stamps(40)]
    # Every frame one period, bursts or not, once the clock has shown it agrees (2 cycles).
    steps = {round(b.time_s - a.time_s, 12) for a, b in itertools.pairwise(estimates[60:])}
    assert steps == {0.0005}
    # A board that cannot broadcast as fast as its config asks (1 ms frames, 0.5 ms
    # configured): its clock, a factor off, wins.
    slow = ObserverStage(configured_period_s=lambda: 0.0005)
    for k in range(1, 300):
        est = slow(frame(k, 1_000 * k), params)
    assert est.time_s == pytest.approx(0.298)
    unknown = ObserverStage(configured_period_s=lambda: None)
    for k in range(1, 300):
        est = unknown(frame(k, 1_000 * k), params)
    assert est.time_s == pytest.approx(0.298)


def test_emulator_truth_has_the_link_inertia_of_the_mujoco_model() -> None:
    """ "Use emulator truth" must close the Link balance: its J_l is MuJoCo's, not the
    point-mass formula of the bench's description (0.7 % off, which doubles the Link error)."""
    emulator = Emulator()
    (truth,) = emulator_truth(SimpleNamespace(emulator=emulator))
    assert truth.j_l == emulator.plant.link_inertia_kgm2(0)  # type: ignore[attr-defined]
    assert truth.j_l != ObserverParams.from_true(emulator.params).j_l
    assert truth.r_m == emulator.params.hyposea.r_ohm
