"""JIMI hops: 10 s on the boom with the balance controller, the squat jump, and ``jimi hop``.

The runs are in-process (``--transport local``): the same boards, datagrams, motion capture
and controller as over UDP, on the emulator's simulated clock, so the result does not depend
on how busy the machine is. Cost: about 1 s of CPU per simulated second of hopping (two
10 s hops, a 13 s and an 8 s pushed run, a 6 s run and a 10 s run that two tests share),
about 2 s for each of the three boom jumps.
"""

from __future__ import annotations

import itertools
import json
import socket
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np
import pytest

from backend.balance.controller import FALLEN_PITCH_RAD
from backend.balance.gait import HopCommand
from backend.balance.jump import JumpParams
from backend.balance.metrics import STROKE_LIMIT_M, HopRecorder
from backend.balance.state import Phase
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S, JOINT_TORQUE_LIMIT_NM, motor_current_step
from console.cli import main as jimi
from console.hop_run import PlantTruth, Push, run_jump, run_local, tumbled
from console.hop_setup import HopRunError, hop_board_config, hop_params
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD, Command, InputMode
from sim.emulator import Emulator, LocalHost
from sim.jimi_sea_plant import HIP, KNEE, JimiSeaPlant
from sim.mocap import MocapSender, MocapSettings, decode_mocap

#: The keys of ``jimi hop``'s report; the console's hop panel reports them too.
HOP_KEYS = {
    "fell",
    "hop_hz",
    "stance_fraction",
    "peak_grf_bw",
    "mean_speed_mps",
    "apex_height_m",
    "peak_torque_nm",
    "peak_speed_rad_s",
    "rotor_energy_j_per_hop",
    "spring_energy_j_per_hop",
    "electrical_energy_j_per_m",
}


def test_boom_hops_for_ten_seconds_in_the_band() -> None:
    phases: list[Phase] = []
    report = run_local("boom", 10.0, on_tick=lambda out, _plant: phases.append(out.phase))
    assert not report["fell"]
    assert 2.0 <= report["hop_hz"] <= 2.2
    assert 0.45 <= report["stance_fraction"] <= 0.55
    assert abs(report["peak_grf_bw"] / report["formula_peak_grf_bw"] - 1.0) < 0.15
    assert report["max_drift_m"] < 0.5
    assert report["faults"] == {"Knee": 0, "Hip": 0}
    assert report["margins"]["torque_nm"] > 0 and report["margins"]["spring_stroke_m"] > 0
    # The controller saw the hops too (from the boards' data), about one stance per stride.
    stances = sum(1 for a, b in itertools.pairwise(phases) if b != a == Phase.FLIGHT)
    assert abs(stances - report["hops"] * 10.0 / report["window_s"]) <= 3
    assert report["mocap"]["fused"] > 1900  # 200 Hz for 10 s, late frames included


def test_free_robot_hops_for_ten_seconds_in_the_band() -> None:
    # The free robot (pitch free) with its pitch from motion capture only; at every phase
    # change the estimated angular momentum about the CoM is compared with the plant's.
    errors: list[float] = []
    last: list[Phase] = []

    def tick(out, plant) -> None:  # type: ignore[no-untyped-def]
        if out.state is None or (last and last[-1] is out.phase):
            return
        last.append(out.phase)
        body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "body"))
        mujoco.mj_subtreeVel(plant.model, plant.data)
        errors.append(abs(out.state.angular_momentum_nms - plant.data.subtree_angmom[body][1]))

    report = run_local("jimi", 10.0, on_tick=tick)
    assert not report["fell"]
    assert 2.0 <= report["hop_hz"] <= 2.2
    assert 0.45 <= report["stance_fraction"] <= 0.55
    assert abs(report["peak_grf_bw"] / report["formula_peak_grf_bw"] - 1.0) < 0.15
    assert report["max_drift_m"] < 0.5
    assert last.count(Phase.STANCE) >= 18  # about 2 hops/s from the boards' data too
    # The per-hop log: every hop of the window but the last, the foot placed under the centre
    # of mass (in place) and the body upright at each touchdown.
    hops = report["per_hop"]
    assert len(hops) >= report["hops"] - 2 >= 14
    assert all(abs(h["foot_ahead_touchdown_m"]) < 0.05 for h in hops)
    assert all(abs(h["pitch_touchdown_rad"]) < 0.2 for h in hops)
    assert all(h["peak_speed_rad_s"]["knee"] > 0.0 for h in hops)
    errors.sort()
    assert errors[len(errors) // 2] < 0.02  # N m s; a hop turns over about 0.2 of it


def test_free_robot_running_keeps_the_knee_within_its_speed_limit() -> None:
    # Issue 8 measured the knee at 12.2 rad/s running at 0.5 m/s (HypoSEA-v2: 10.6), with
    # the foot touching down at 0.62 m from the centre of mass; 6 s at 0.5 m/s get to about
    # 0.3 m/s, where that leg length already put the knee at 11.7 rad/s. At lift-off the
    # estimated speed is compared with the plant's: with the foot taken as pinned (it is a
    # rolling ball) the estimate was 0.067 m/s fast there (median).
    errors: list[float] = []
    last: list[Phase] = []

    def tick(out, plant) -> None:  # type: ignore[no-untyped-def]
        lifted = bool(last) and last[-1] is Phase.STANCE and out.phase is Phase.FLIGHT
        last.append(out.phase)
        if lifted and plant.time_s > 2.0:
            body = int(mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "body"))
            mujoco.mj_subtreeVel(plant.model, plant.data)
            errors.append(abs(out.state.com_v_xz[0] - plant.data.subtree_linvel[body][0]))

    report = run_local("jimi", 6.0, HopCommand(speed_mps=0.5), on_tick=tick)
    assert not report["fell"]
    assert report["peak_speed_rad_s"]["knee"] <= 10.6
    assert report["margins"]["speed_rad_s"] > 0.0
    assert report["margins"]["torque_nm"] > 0.0
    hops = report["per_hop"]
    assert hops[-1]["speed_mps"] > 0.2  # it runs
    assert all(h["peak_speed_rad_s"]["knee"] <= 10.6 for h in hops)
    errors.sort()
    assert len(errors) >= 6
    assert errors[len(errors) // 2] < 0.03  # m/s


@pytest.fixture(scope="module")
def boom_at_one_metre_per_second() -> tuple[dict[str, Any], int, int]:
    """10 s of the unpushed boom at 1.0 m/s: the report, and the stance ticks counted in
    all and with the push gain's part of the speed error non-zero."""
    ticks = [0, 0]

    def tick(out, _plant) -> None:  # type: ignore[no-untyped-def]
        if out.phase is Phase.STANCE:
            ticks[0] += 1
            ticks[1] += out.speed_error_far_mps != 0.0

    report = run_local("boom", 10.0, HopCommand(speed_mps=1.0), on_tick=tick)
    return report, ticks[0], ticks[1]


def _steady_mean_mps(report: dict[str, Any]) -> float:
    strides = [h["speed_mps"] for h in report["per_hop"] if h["t_s"] > 7.5]
    return sum(strides) / len(strides)


def test_boom_runs_at_one_metre_per_second(
    boom_at_one_metre_per_second: tuple[dict[str, Any], int, int],
) -> None:
    # Issue 8: the boom fell running at 1.0 m/s. The command is approached at 0.15 m/s^2 (1.0
    # at 6.7 s); from 7.5 s every stride holds within 10 % of it, at about 2.1 hops/s, the
    # knee within its 10.6 rad/s. With the swing done at 75 % of the flight the hip lagged
    # and the strides broke down at about 7 s (0.84, then 0.31 m/s).
    report, stance_ticks, far_ticks = boom_at_one_metre_per_second
    assert not report["fell"]
    strides = [h for h in report["per_hop"] if h["t_s"] > 7.5]
    assert len(strides) >= 4
    assert all(abs(h["speed_mps"] - 1.0) <= 0.1 for h in strides)
    assert all(2.0 <= 1.0 / (h["stance_s"] + h["flight_s"]) <= 2.2 for h in strides)
    assert report["peak_speed_rad_s"]["knee"] <= JOINT_SPEED_LIMIT_RAD_S
    assert report["margins"]["torque_nm"] > 0.0
    # The push gain never acts on the unpushed gait: the estimated speed dips to about 0.3
    # m/s in the first 16 ms of each stance (the foot lands still moving with the body),
    # which gave it 362 ticks of 15 s before it was left out of the touchdown transient.
    assert stance_ticks > 4000
    assert far_ticks == 0


def test_boom_running_at_one_metre_per_second_recovers_a_push_at_touchdown(
    boom_at_one_metre_per_second: tuple[dict[str, Any], int, int],
) -> None:
    # +10 N s (1.2 m/s of the centre of mass's speed, over 0.1 s) from 13 ms before a
    # touchdown: that stance must brake it. With the steady gait's speed correction alone it
    # ran its full length with the foot swept 0.34 m behind and the robot fell at 10.8 s.
    # 13 s of plant time, about 10 s of CPU.
    at = 10.023
    report = run_local("boom", 13.0, HopCommand(speed_mps=1.0), push=Push(at_s=at, impulse_ns=10.0))
    assert not report["fell"]
    # The push lands just before a touchdown (a gait whose phase moved would test another
    # case: pushed 31 ms before the touchdown, this gait falls, docs/balance-controller.md).
    touchdown = min(h["t_s"] for h in report["per_hop"] if h["t_s"] > at)
    assert touchdown - at < 0.03
    # The strides after it are back at the unpushed run's own (0.905-0.929 m/s about a
    # 0.917 mean, short of the command: the Raibert placement's steady error).
    steady = _steady_mean_mps(boom_at_one_metre_per_second[0])
    after = [h for h in report["per_hop"] if h["t_s"] > 11.0]
    assert len(after) >= 3
    assert all(abs(h["speed_mps"] - steady) <= 0.05 for h in after)


def test_free_robot_recovers_a_push() -> None:
    # 2 N s forward on the body (0.24 m/s of the centre of mass's speed), through the plant.
    report = run_local("jimi", 8.0, push=Push(at_s=5.0, impulse_ns=2.0))
    assert not report["fell"]
    assert report["push"]["impulse_ns"] == 2.0
    assert report["max_drift_m"] < 0.5
    # The per-hop log shows the push and the recovery: unpushed, no stride is faster than
    # 0.02 m/s; the push's stride runs at about 0.24 m/s, the last one is back near rest.
    after = [h["speed_mps"] for h in report["per_hop"] if h["t_s"] > 4.5]
    assert max(after) > 0.15
    assert abs(after[-1]) < 0.1


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"at_s": -1.0, "impulse_ns": 2.0}, "at_s"),
        ({"at_s": 1.0, "impulse_ns": float("nan")}, "impulse"),
        ({"at_s": 1.0, "impulse_ns": 2.0, "duration_s": 0.0}, "duration"),
    ],
)
def test_push_refuses_bad_values(kwargs: dict[str, float], says: str) -> None:
    with pytest.raises(HopRunError, match=says):
        Push(**kwargs)


def test_squat_jump_on_the_boom_keeps_the_push_within_the_speed_limit() -> None:
    # Issue 8: the jump pushed the knee to 15 rad/s for 0.39 m. Within 10.6 rad/s the
    # model's bound is 0.2415 m (backend/balance/jump_bound.py); the capped push reaches
    # 0.194 m, 80 % of it, with the knee at 9.56 rad/s while the foot is on the ground.
    report = run_jump("boom")
    assert not report["fell"]
    bound = report["bound"]
    assert abs(bound["height_m"] - 0.2415) < 0.002
    assert bound["seed_jump_m"] == 0.36 and bound["height_m"] < 0.36
    assert 0.75 * bound["height_m"] <= report["jump_height_m"] <= bound["height_m"]
    assert report["push_peak_speed_rad_s"]["knee"] <= 10.6
    assert report["push_peak_speed_rad_s"]["hip"] <= 10.6
    # The whole jump, landing included, keeps every joint within 65 Nm, 10.6 rad/s and the
    # spring's 48 mm, and the report's margins are those of its peaks.
    margins = report["margins"]
    assert margins["torque_nm"] > 0.0 and margins["speed_rad_s"] > 0.0
    assert margins["spring_stroke_m"] > 0.0
    assert max(report["peak_speed_rad_s"].values()) < JOINT_SPEED_LIMIT_RAD_S
    assert max(report["peak_torque_nm"].values()) < JOINT_TORQUE_LIMIT_NM
    assert max(report["peak_spring_stroke_m"].values()) < STROKE_LIMIT_M
    # The landing was reached (None otherwise) and kept within the limit.
    landing = report["landing_peak_speed_rad_s"]
    assert landing is not None
    assert 0.0 < max(landing.values()) < JOINT_SPEED_LIMIT_RAD_S


def test_squat_jump_landing_needs_the_swing_leg_retraction() -> None:
    # Landing on a knee at rest, the soft spring holds the body only after the knee has flexed
    # beyond 10.6 rad/s (10.9 at the start of this work); flexing it just before contact
    # keeps the landing within the limit (the test above). One jump, 3 s of CPU.
    report = run_jump("boom", params=JumpParams(retract_nm=0.0))
    assert not report["fell"]
    assert report["landing_peak_speed_rad_s"]["knee"] > 10.6


def test_uncapped_jump_passes_the_seed_figure_beyond_the_speed_limit() -> None:
    # Without the cap the push clears the seed's 36 cm, but only by exceeding 10.6 rad/s:
    # the bound's claim that 36 cm needs a faster knee, seen on the plant.
    report = run_jump("boom", params=JumpParams(speed_limit_rad_s=0.0))
    assert not report["fell"]
    assert report["jump_height_m"] >= 0.36
    assert (
        report["push_peak_speed_rad_s"]["knee"] > report["bound"]["knee_speed_for_seed_jump_rad_s"]
    )


def test_a_pitch_beyond_the_guard_is_a_fall_wherever_the_hip_is() -> None:
    # The rule that reports a tumbled jump as a fall (the free robot's jump once went onto its
    # front, 2.8 rad, with the hip above 0.3 m and read as landed): any one sample past the hop
    # controller's guard, onto the front or the back, and nothing within it.
    guard = FALLEN_PITCH_RAD
    assert not tumbled([0.0, 0.3, -(guard - 0.01), guard])
    assert not tumbled([])
    assert tumbled([0.0, 0.1, guard + 0.01, 0.2])
    assert tumbled(np.array([0.0, -(guard + 0.01)]))
    assert tumbled([0.0, 2.8, 0.0])


def test_the_truth_pairs_a_steps_current_with_the_motion_over_it() -> None:
    # The plant applies the current it finds at a step's start, i_k, while the rotor turns by
    # q_(k+1) - q_k (sim/sea_plant.py), and the winding relaxes over the step at that speed.
    # So the motor's work over a step is K_T i_k (q_(k+1) - q_k), here from the rotor's angles,
    # and the electrical energy the step's voltage times the current's integral, here from
    # 100 exact sub-steps of the winding at the step's speed (q_(k+1) - q_k) / dt. 0.2 s of
    # the boom standing with its boards holding, the knee's rotor set 0.2 rad (at the joint)
    # deeper at the start, a record after every step.
    emulator = Emulator("boom", params=hop_params())
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    host = LocalHost(emulator)
    for k, fw in enumerate(emulator.firmwares):
        host.arm(k, hop_board_config(fw.loop.position))
    knee_counts = emulator.firmwares[KNEE].loop.position + round(0.2 * 17 * COUNTS_PER_RAD)
    host.send(KNEE, Command(int(InputMode.POSITION), knee_counts, 0.0, 0))
    recorder = HopRecorder(rate_hz=1.0 / plant.dt, mass_kg=8.3)
    truth = PlantTruth(emulator, plant, recorder)
    dt = plant.dt
    work = electrical = work_one_sample = 0.0
    for _ in range(400):
        before = [(plant.sense(b).q_r_rad, plant.actuator(b).current_a) for b in (KNEE, HIP)]
        truth.step()
        truth.record()
        host.drain()
        for b, (q_r, i_k) in zip((KNEE, HIP), before, strict=True):
            after, drive = plant.sense(b), plant.actuator(b)
            sea, v = drive.params, drive.voltage_v
            if v is None:
                continue
            w = (after.q_r_rad - q_r) / dt
            work += sea.k_t_nm_per_a * i_k * (after.q_r_rad - q_r)
            work_one_sample += sea.k_t_nm_per_a * after.current_a * after.w_r_rad_s * dt
            # Simpson's rule over the winding's current at 100 sub-steps.
            currents = [i_k]
            for _sub in range(100):
                currents.append(motor_current_step(currents[-1], v, w, dt / 100, sea))
            weights = [1] + [4 if j % 2 else 2 for j in range(1, 100)] + [1]
            charge = sum(c * wt for c, wt in zip(currents, weights, strict=True)) * dt / 300
            electrical += v * charge
    assert all(fw.faults == 0 for fw in emulator.firmwares)
    assert abs(work) > 0.05 and electrical > 1.0  # J: the motors did work
    assert float(recorder.array("p_rotor").sum() * dt) == pytest.approx(work, rel=1e-9)
    assert float(recorder.array("p_elec").sum() * dt) == pytest.approx(electrical, rel=1e-9)
    # One sample's current and speed (the old pairing) are measurably off.
    assert abs(work_one_sample - work) > 1e-3 * abs(work)


def test_cli_hop_reports_the_contract_keys(capsys) -> None:  # type: ignore[no-untyped-def]
    code = jimi(["hop", "--scenario", "boom", "--seconds", "3", "--transport", "local", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= HOP_KEYS
    assert set(report["apex_height_m"]) == {"mean", "std"}
    assert report["transport"] == "local" and report["scenario"] == "boom"


def test_hop_over_udp_ticks_on_both_boards() -> None:
    # The emulator in a child process in real time, the controller here on the boards'
    # telemetry over loopback (console.hop_tick.HopTick, shared with the console's panel).
    # 2 s of real time plus the child's start; how well it hops depends on the machine's load,
    # so only the tick's work is asserted: telemetry in, commands out, motion capture fused.
    from console.hop_udp import run_udp

    report = run_udp("boom", 2.0)
    assert report["transport"] == "udp"
    assert report["control_hz"] > 0.0
    assert report["mocap"]["fused"] > 0
    assert set(report) >= HOP_KEYS


async def test_the_tick_waits_for_a_fresh_frame_of_each_board() -> None:
    from console.hop_setup import hop_controller, hop_params
    from console.hop_tick import STALE_US, HopTick
    from drivers.client import BoardNetwork, monotonic_us
    from tests.test_recording import _frame

    def frame(board: str, seq: int, age_us: int = 0) -> TelemetryFrame:
        return replace(_frame(seq), board=board, board_time_us=monotonic_us() - age_us)

    network = await BoardNetwork.open("127.0.0.1")
    try:  # the clients are never started: nothing is sent
        knee = network.board("127.0.0.1", 9, name="Knee")
        hip = network.board("127.0.0.1", 10, name="Hip")
        tick = HopTick(hop_controller("boom", hop_params().hyposea, HopCommand(), None), knee, hip)
        assert not tick.offer(frame("Knee", 1))
        assert not tick.offer(frame("Knee", 2))  # two of one board do not make a pair
        assert tick.offer(frame("Hip", 3))
        assert not tick.offer(frame("Knee", 4)) and not tick.offer(frame("Knee", 5))
        assert not tick.offer(frame("Hip", 6, age_us=10 * STALE_US))  # stale: not fresh
        assert tick.stale == 1
        assert tick.offer(frame("Hip", 7))
    finally:
        await network.close()


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["hop", "--speed", "5", "--transport", "local"], "speed_mps"),
        (["hop", "--seconds", "0.5", "--transport", "local"], "--seconds"),
        (["hop", "--transport", "carrier-pigeon"], "--transport"),
        (["hop", "--control-hz", "300", "--transport", "local"], "--control-hz"),
        (["hop", "--push", "2", "--transport", "udp"], "--push needs --transport local"),
        (["hop", "--push", "500", "--transport", "local"], "push impulse"),
        (["hop", "--push", "2", "--push-s", "3", "--transport", "local"], "push duration"),
        (["hop", "--push-s", "0.3", "--transport", "local"], "need --push N_S"),
        (
            ["hop", "--seconds", "5", "--push", "2", "--push-at", "4.95", "--transport", "local"],
            "after the run's --seconds 5",
        ),
        (["jump", "--transport", "udp"], "in-process only"),
    ],
)
def test_cli_refuses_bad_requests(argv: list[str], says: str, capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(argv) == 2
    assert says in capsys.readouterr().err


def test_run_refuses_the_stand() -> None:
    with pytest.raises(HopRunError, match="--scenario"):
        run_local("stand", 2.0)


class _Pose:
    x_m = 0.0
    z_m = 0.54
    pitch_rad = 0.0


def test_mocap_sender_delivers_frames_over_loopback() -> None:
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(1.0)
    sender = MocapSender(lambda: _Pose(), receiver.getsockname(), MocapSettings(seed=1))
    try:
        for step in range(400):  # 0.2 s of a 2 kHz loop, in simulated nanoseconds
            sender.pump(step * 500_000)
        frames = []
        for _ in range(sender.sent):
            frames.append(decode_mocap(receiver.recv(256))[1])
    finally:
        sender.close()
        receiver.close()
    assert 25 <= len(frames) <= 40
    assert all(f.z_m == pytest.approx(0.54, abs=0.01) for f in frames)
