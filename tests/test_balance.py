"""The balance controller's parts: the seed's rules, the spring map, contact force, motion
capture codec and stream, the estimator's fusion of late frames, the report's filters."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from backend.balance.contact import ContactThresholds, foot_force_n
from backend.balance.errors import BalanceError
from backend.balance.estimator import StateEstimator
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.jump import JumpParams
from backend.balance.metrics import _debounced, low_pass_50hz
from backend.balance.rules import (
    GRAVITY,
    centroidal_torque_nm,
    horizontal_grf_n,
    leg_polar,
    peak_grf_n,
    sinusoid_peak_for_impulse,
)
from backend.balance.state import JointSample, MocapSample
from backend.balance.torque import SeaTorqueMap
from backend.control.sea import rotor_setpoint
from backend.hyposea import HypoSeaParams
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from sim.mocap import (
    MOCAP_DATAGRAM_BYTES,
    MocapError,
    MocapSettings,
    MocapStream,
    decode_mocap,
    encode_mocap,
)


def _integral(f, a: float, b: float, n: int = 20_000) -> float:  # type: ignore[no-untyped-def]
    t = np.linspace(a, b, n + 1)
    y = np.array([f(x) for x in t])
    return float(np.sum((y[1:] + y[:-1]) * 0.5) * (b - a) / n)


def test_peak_grf_balances_gravity_over_a_stride() -> None:
    m, ts, tf = 8.3, 0.245, 0.215
    peak = peak_grf_n(m, ts, tf)
    impulse = _integral(lambda t: peak * math.sin(math.pi * t / ts), 0.0, ts)
    assert impulse == pytest.approx(m * GRAVITY * (ts + tf), rel=1e-6)
    assert peak_grf_n(m, 0.25, 0.25) == pytest.approx(math.pi * m * GRAVITY)  # 50 %: pi BW


def test_replanned_peak_delivers_the_remaining_impulse() -> None:
    ts = 0.245
    for t0 in (0.0, 0.05, 0.12):
        peak = sinusoid_peak_for_impulse(30.0, t0, ts)
        rest = _integral(lambda t, p=peak: p * math.sin(math.pi * t / ts), t0, ts)
        assert rest == pytest.approx(30.0, rel=1e-6)
    assert sinusoid_peak_for_impulse(30.0, ts, ts) == 0.0


def test_horizontal_force_has_the_asked_moment_about_the_com() -> None:
    com, foot = (0.03, 0.62), (-0.02, 0.02)
    fz = 250.0
    along = horizontal_grf_n(fz, 0.0, com, foot)
    assert along / fz == pytest.approx((com[0] - foot[0]) / (com[1] - foot[1]))  # through the CoM
    for tau_c in (-12.0, 7.5):
        fx = horizontal_grf_n(fz, tau_c, com, foot)
        # Moment about +y of the force at the foot, about the CoM: r_z F_x - r_x F_z.
        rx, rz = foot[0] - com[0], foot[1] - com[1]
        assert rz * fx - rx * fz == pytest.approx(tau_c)
    assert leg_polar(com, foot).theta_l_rad > 0  # CoM ahead of the foot
    with pytest.raises(BalanceError, match="above the foot"):
        horizontal_grf_n(fz, 0.0, (0.0, 0.03), (0.0, 0.02))


def test_centroidal_torque_opposes_pitch_and_momentum() -> None:
    assert centroidal_torque_nm(0.1, 0.0, 60.0, 20.0) < 0.0
    assert centroidal_torque_nm(0.0, -0.5, 60.0, 20.0) > 0.0


def test_spring_map_matches_the_torque_loop() -> None:
    for p in (HypoSeaParams(), HypoSeaParams(pretension_m=0.02), HypoSeaParams(pretension_m=0.0)):
        fast = SeaTorqueMap(p)
        top = 0.99 * fast.tau_max_nm
        for tau in np.linspace(-top, top, 301):
            for link in (-0.6, 1.2):
                slow = rotor_setpoint(float(tau), link, p, saturate=True).counts
                assert abs(fast.rotor_counts(float(tau), link) - slow) <= 1
        assert fast.deflection_rad(1e6) == pytest.approx(
            rotor_setpoint(1e6, 0.0, p, saturate=True).deflection.deflection_rad, abs=0.05
        )


def test_foot_force_inverts_the_static_joint_torques() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.BOOM))
    data = dyn.create_data()
    q = dyn.home()
    jac = np.asarray(dyn.world_J_foot(data, q))[[0, 2]][:, -2:]
    f = np.array([12.0, 180.0])
    tau = -jac.T @ f  # (hip, knee) torques that hold the ground force statically
    assert foot_force_n(dyn, data, q, (float(tau[0]), float(tau[1]))) == pytest.approx(tuple(f))


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda: HopCommand(speed_mps=3.0), "speed_mps"),
        (lambda: HopCommand(hop_height_m=0.5), "hop_height_m"),
        (lambda: GaitParams(stance_s=0.05), "stance_s"),
        (lambda: GaitParams(touchdown_leg_m=0.7), "touchdown_leg_m"),
        (lambda: GaitParams(swing_kp=math.nan), "swing_kp"),
        (lambda: ContactThresholds(liftoff_bw=0.5), "hysteresis"),
        (lambda: JumpParams(speed_margin=1.2), r"speed_margin .* must lie in \(0, 1\]"),
        (lambda: JumpParams(speed_margin=0.0), r"speed_margin .* must lie in \(0, 1\]"),
        (lambda: JumpParams(speed_margin=math.nan), r"speed_margin .* must lie in \(0, 1\]"),
    ],
)
def test_bad_settings_are_refused(make, says: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(BalanceError, match=says):
        make()


def test_hop_height_gives_the_flight_time() -> None:
    cmd = HopCommand(hop_height_m=0.057)
    assert GRAVITY * cmd.flight_s**2 / 8.0 == pytest.approx(0.057)
    assert cmd.liftoff_speed_mps == pytest.approx(GRAVITY * cmd.flight_s / 2.0)


# ----------------------------------------------------------------------------- motion capture
def test_mocap_datagram_round_trip_and_refusals() -> None:
    sample = MocapSample(12.345678, 0.1, 0.54, -0.02)
    data = encode_mocap(7, sample)
    assert len(data) == MOCAP_DATAGRAM_BYTES
    seq, back = decode_mocap(data)
    assert seq == 7
    assert back.t_capture_s == pytest.approx(sample.t_capture_s, abs=1e-6)
    assert (back.x_m, back.z_m, back.pitch_rad) == (0.1, 0.54, -0.02)
    with pytest.raises(MocapError, match="bytes"):
        decode_mocap(data[:-1])
    with pytest.raises(MocapError, match="start with"):
        decode_mocap(b"XXXX" + data[4:])
    with pytest.raises(MocapError, match="non-finite"):
        decode_mocap(encode_mocap(1, MocapSample(1.0, math.nan, 0.0, 0.0)))
    with pytest.raises(MocapError, match="rate_hz"):
        MocapSettings(rate_hz=0.0)


class _Pose:
    x_m = 0.25
    z_m = 0.5
    pitch_rad = 0.01


def test_mocap_frames_arrive_late_irregular_and_sometimes_out_of_order() -> None:
    stream = MocapStream(lambda: _Pose(), MocapSettings(seed=3))
    arrivals: list[tuple[int, MocapSample]] = []
    for step in range(20_000):  # 10 s at 2 kHz
        now = 1_000_000_000 + step * 500_000
        arrivals += [(now, decode_mocap(d)[1]) for d in stream.poll(now)]
    assert 1990 <= len(arrivals) <= 2000  # 200 Hz, the last few still on their way
    delays = [now * 1e-9 - s.t_capture_s for now, s in arrivals]
    assert min(delays) >= stream.settings.base_latency_s - 5e-4  # arrival is seen at a step
    assert max(delays) > 0.015  # stalls
    captures = [s.t_capture_s for _, s in arrivals]
    assert any(b < a for a, b in itertools.pairwise(captures))  # reordered
    again = MocapStream(lambda: _Pose(), MocapSettings(seed=3))
    assert again.poll(10**9) == MocapStream(lambda: _Pose(), MocapSettings(seed=3)).poll(10**9)


# ---------------------------------------------------------------------------------- estimator
def _joints(t: float, dyn: JimiDynamics) -> tuple[JointSample, JointSample]:
    hip, knee = (float(x) for x in dyn.home()[-2:])
    return JointSample(t, hip, 0.0, 0.0), JointSample(t, knee, 0.0, 0.0)


def test_estimator_fuses_late_frames_by_capture_time() -> None:
    """A robot falling freely with its legs still: frames 20-40 ms late must not lag the
    estimate by their latency; a wrong start velocity is corrected."""
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.BOOM))
    est = StateEstimator(dyn)
    x0, z0, vx, vz0 = 0.0, 1.0, 0.3, 1.0

    def truth(t: float) -> tuple[float, float]:
        return x0 + vx * t, z0 + vz0 * t - 0.5 * GRAVITY * t * t

    rng = np.random.default_rng(1)
    queue: list[tuple[float, MocapSample]] = []
    errors = []
    for k in range(700):  # 0.7 s at 1 kHz
        t = k * 1e-3
        if k % 5 == 0:
            x, z = truth(t)
            queue.append((t + rng.uniform(0.02, 0.04), MocapSample(t, x, z, 0.0)))
        due = [s for when, s in queue if when <= t]
        queue = [(when, s) for when, s in queue if when > t]
        hip, knee = _joints(t, dyn)
        state = est.update(hip, knee, due, stance=False)
        if state is not None and t > 0.6:
            errors.append(abs(float(state.q[1]) - truth(t)[1]))
    # Started from a frame 20-40 ms old with 1 m/s of vertical speed unknown; 0.6 s later
    # the estimate is within 3 mm (the frames themselves are 20-40 ms, 2 to 4 cm, behind).
    assert max(errors) < 0.003
    counters = est.counters()
    assert counters.fused > 60 and counters.latency_s_max > 0.02


def test_estimator_drops_old_frames_and_holds_early_ones() -> None:
    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.BOOM))
    est = StateEstimator(dyn)
    z = float(dyn.home()[1])
    for k in range(100):
        hip, knee = _joints(1.0 + k * 1e-3, dyn)
        est.update(hip, knee, [MocapSample(1.0 + k * 1e-3, 0.0, z, 0.0)], stance=True)
    fused = est.counters().fused
    # One frame older than the history, one 50 ms ahead of the joint data (a host reading
    # a backlog of telemetry), and 60 more ahead: the queue keeps 50.
    early = [MocapSample(1.15 + k * 1e-3, 0.0, z, 0.0) for k in range(61)]
    est.update(*_joints(1.1, dyn), [MocapSample(0.5, 0.0, z, 0.0), *early], stance=True)
    c = est.counters()
    assert (c.too_old, c.from_future, c.fused) == (1, 11, fused)
    for k in range(1, 120):  # the joint data catch up: the waiting frames are fused
        est.update(*_joints(1.1 + k * 1e-3, dyn), stance=True)
    assert est.counters().fused == fused + 50
    with pytest.raises(BalanceError, match="back in time"):
        est.update(*_joints(1.05, dyn))


# ------------------------------------------------------------------------------------ report
def test_low_pass_passes_slow_and_stops_fast() -> None:
    t = np.arange(0, 2.0, 1e-3)
    slow = np.sin(2 * math.pi * 4.0 * t)
    fast = np.sin(2 * math.pi * 300.0 * t)
    assert np.abs(low_pass_50hz(slow, 1000.0)[500:]).max() == pytest.approx(1.0, abs=0.02)
    assert np.abs(low_pass_50hz(fast, 1000.0)[500:]).max() < 0.05


def test_short_gaps_in_contact_are_a_bounce_not_a_flight() -> None:
    contact = np.array([0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 1], dtype=bool)
    merged = _debounced(contact, 3)
    assert merged.tolist() == [0, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 1]


def test_stance_pitch_task_gives_the_asked_force_and_pitch_acceleration() -> None:
    from backend.balance.pitch import stance_pitch_dynamics

    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    data = dyn.create_data()
    q = dyn.home()
    v = np.array([0.1, -0.3, 0.2, 0.0, 0.0])
    jac = np.asarray(dyn.world_J_foot(data, q))[[0, 2]]
    v[3:] = -np.linalg.solve(jac[:, 3:], jac[:, :3] @ v[:3])  # the foot at rest
    qdd, f, tau = stance_pitch_dynamics(dyn, data, q, v, 200.0, -3.0)
    assert f[1] == pytest.approx(200.0)
    assert qdd[2] == pytest.approx(-3.0)
    jdot_v = np.asarray(dyn.world_Jdot_v_foot(data, q, v))[[0, 2]]
    assert jac @ qdd + jdot_v == pytest.approx(np.zeros(2), abs=1e-9)  # the foot stays put
    terms = dyn.terms(data, q, v)
    residual = (
        terms.mass_matrix @ qdd + terms.coriolis_v + terms.gravity - jac.T @ f - dyn.selection @ tau
    )
    assert residual == pytest.approx(np.zeros(5), abs=1e-9)


def test_flight_solve_without_pitch_weight_is_the_seeds_flight_dynamics() -> None:
    from backend.balance.pitch import flight_weighted_torques
    from backend.robot.inverse_dynamics import flight_inverse_dynamics

    dyn = JimiDynamics(jimi_description(reflect_rotor=False), Scenario(Mount.FREE))
    data = dyn.create_data()
    q = dyn.home()
    v = np.array([0.1, 0.8, 0.3, -1.0, 2.0])
    seed = flight_inverse_dynamics(dyn, data, q, v, np.array([2.0, -5.0]))
    ours = flight_weighted_torques(dyn, data, q, v, (2.0, -5.0), 40.0, (1.0, 1.0, 0.0))
    assert ours == pytest.approx(seed.tau_nm, abs=1e-8)
    # All weight on the pitch: the body's pitch acceleration is what was asked for.
    tau = flight_weighted_torques(dyn, data, q, v, (0.0, 0.0), -7.0, (0.0, 0.0, 1.0))
    terms = dyn.terms(data, q, v)
    qdd = np.linalg.solve(terms.mass_matrix, dyn.selection @ tau - terms.coriolis_v - terms.gravity)
    assert qdd[2] == pytest.approx(-7.0)
