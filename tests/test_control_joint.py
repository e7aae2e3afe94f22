"""Joint-space control of the stand leg: PID anti-windup, computed torque with model error,
and the five PD variants of the direct-drive-arm study, on pinocchio's forward dynamics."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

from backend.control import ControlError, StandLeg, quintic, scaled_description
from backend.control.controllers import Pid
from backend.control.joint import (
    AntiWindup,
    PdGains,
    PdVariant,
    PidGains,
    PidState,
    PidTick,
    computed_torque,
    feedforward_control,
    feedforward_torque,
    pd_torque,
    pid_step,
)
from backend.control.trajectory import Polynomial, TrajectorySample
from backend.robot import JimiDynamics, Mount, Scenario, jimi_description
from sim.jimi_plant import JimiPlant

#: Hip clamped 1 m up: the foot swings clear of the force plate (a free 2-link arm).
SCENARIO = Scenario(Mount.STAND, stand_hip_height_m=1.0)
DT_S = 1e-3
Law = Callable[[TrajectorySample, npt.NDArray[np.float64], npt.NDArray[np.float64]], object]


@pytest.fixture(scope="module")
def plant() -> StandLeg:
    """The "true" leg: exact model (joint friction b qd included), integrated with aba."""
    return StandLeg.build(scenario=SCENARIO)


@pytest.fixture(scope="module")
def move(plant: StandLeg) -> Polynomial:
    """A brisk quintic: hip +0.8 rad, knee -0.9 rad in 0.8 s from home."""
    q0 = plant.dynamics.home()
    return quintic(q0, q0 + np.array([0.8, -0.9]), 0.8)


def simulate(plant: StandLeg, traj: Polynomial, law: Law, duration_s: float) -> np.ndarray:
    """Semi-implicit Euler on aba; returns the tracking error norm after every step."""
    model, data = plant.dynamics.model, plant.dynamics.create_data()
    q = np.array(traj.sample(0.0).position)
    v = np.zeros(2)
    errors = []
    for k in range(round(duration_s / DT_S)):
        tau = np.asarray(law(traj.sample(k * DT_S), q, v), dtype=np.float64)
        v = v + pin.aba(model, data, q, v, tau - plant.damping * v) * DT_S
        q = q + v * DT_S
        errors.append(float(np.linalg.norm(traj.sample((k + 1) * DT_S).position - q)))
    return np.array(errors)


def _pid_run(mode: AntiWindup) -> tuple[float, float]:
    """A 1-dof inertia against a constant load, a 1 rad step, a torque limit of 4 Nm."""
    gains = PidGains.make(40.0, 150.0, 3.0, 4.0, dim=1, anti_windup=mode)
    state, theta, omega, inertia = PidState.zero(1), np.zeros(1), np.zeros(1), 0.05
    history = []
    for _ in range(4000):
        out = pid_step(gains, state, 1.0 - theta, -omega, DT_S)
        state = out.state
        omega = omega + (out.output - 1.5 - 0.05 * omega) / inertia * DT_S
        theta = theta + omega * DT_S
        history.append(float(theta[0]))
    return max(history) - 1.0, abs(history[-1] - 1.0)


def test_pid_anti_windup_prevents_the_saturation_overshoot() -> None:
    wound, wound_final = _pid_run(AntiWindup.NONE)
    clamped, clamped_final = _pid_run(AntiWindup.CLAMP)
    back, back_final = _pid_run(AntiWindup.BACK_CALCULATION)
    assert wound > 0.3  # the integrator wound up while the torque sat at its limit
    assert clamped < wound / 5 and back < wound / 5
    assert max(wound_final, clamped_final, back_final) < 1e-6  # the integral removes the load


def test_pid_limits_and_validation() -> None:
    gains = PidGains.make([10.0, 10.0], 0.0, 0.0, [1.0, 2.0])
    out = pid_step(gains, PidState.zero(), [5.0, -5.0], [0.0, 0.0], DT_S)
    np.testing.assert_allclose(out.output, [1.0, -2.0])
    assert out.saturated.all()
    with pytest.raises(ControlError, match="kp"):
        PidGains.make(-1.0, 0.0, 0.0, 1.0)
    with pytest.raises(ControlError, match="output_limit"):
        PidGains.make(1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ControlError, match="dt_s"):
        pid_step(gains, PidState.zero(), [0.0, 0.0], [0.0, 0.0], 0.0)


@pytest.mark.parametrize("mode", list(AntiWindup))
def test_the_float_pid_is_pid_step_bit_for_bit(mode: AntiWindup) -> None:
    # Errors wide enough to saturate either way, zeros (np.sign 0) and a knee without
    # integral gain (the back-calculation's ki = 0 branch); NaN errors too: they stay NaN.
    gains = PidGains.make([15.0, 5.0], [120.0, 0.0], [1.0, 0.3], [30.0, 4.0], anti_windup=mode)
    rng = np.random.default_rng(3)
    tick, state = PidTick(gains), PidState.zero()
    saturated = 0
    for k in range(2000):
        e, de = rng.normal(0.0, 1.5, 2), rng.normal(0.0, 10.0, 2)
        if k % 97 == 0:
            e[k % 2] = 0.0
        if k == 1999:
            e[1] = np.nan
        dt = float(rng.uniform(5e-4, 3e-3))
        want = pid_step(gains, state, e, de, dt)
        got = tick.step(*e.tolist(), *de.tolist(), dt)
        np.testing.assert_array_equal(np.array(got), want.output)
        state = want.state
        np.testing.assert_array_equal(tick.state.integral, state.integral)
        saturated += int(want.saturated.any())
    assert 100 < saturated < 1900


def test_the_float_pid_refuses_a_bad_dt_and_keeps_its_integral() -> None:
    tick = PidTick(PidGains.make(1.0, 1.0, 0.0, 10.0))
    tick.step(1.0, 1.0, 0.0, 0.0, 1e-3)
    before = tick.state.integral.copy()
    for dt in (0.0, -1e-3, float("nan"), float("inf")):
        with pytest.raises(ControlError, match="dt_s"):
            tick.step(1.0, 1.0, 0.0, 0.0, dt)
    np.testing.assert_array_equal(tick.state.integral, before)
    with pytest.raises(ControlError, match="two joints"):
        PidTick(PidGains.make(1.0, 1.0, 0.0, 10.0, dim=3))


def test_the_pid_s_gains_are_those_it_runs_with() -> None:
    # The tick reads its gains once: assigning them there would change nothing, so it is
    # refused; the controller's assignment builds a new tick and keeps the integral.
    tick = PidTick(PidGains.make(1.0, 1.0, 0.0, 10.0))
    with pytest.raises(AttributeError):
        tick.gains = PidGains.make(2.0, 1.0, 0.0, 10.0)  # type: ignore[misc]
    pid = Pid()
    pid._tick.step(0.5, -0.25, 0.0, 0.0, 0.01)  # some integral to keep
    before = pid.state.integral.copy()
    stiffer = PidGains.make(3.0, 2.0, 0.1, 5.0)
    pid.gains = stiffer
    assert pid.gains is stiffer
    np.testing.assert_array_equal(pid.state.integral, before)
    want = pid_step(stiffer, PidState(before), [1.0, 4.0], [0.0, 0.0], 0.01)
    np.testing.assert_array_equal(np.array(pid._tick.step(1.0, 4.0, 0.0, 0.0, 0.01)), want.output)
    with pytest.raises(ControlError, match="PidGains"):
        pid.gains = (3.0, 2.0)  # type: ignore[assignment]
    assert pid.gains is stiffer


def test_computed_torque_tracks_exactly_and_degrades_boundedly_with_model_error(
    plant: StandLeg, move: Polynomial
) -> None:
    gains = PdGains.critically_damped(30.0)
    worst = {}
    for factor in (1.0, 1.2, 0.8):
        model = StandLeg.build(scenario=SCENARIO, model_error=factor)
        errors = simulate(
            plant, move, lambda r, q, v, m=model: computed_torque(gains, m, r, q, v), 1.2
        )
        worst[factor] = errors.max()
    assert worst[1.0] < 5e-4  # only the integrator's discretization is left
    for factor in (1.2, 0.8):
        assert 3 * worst[1.0] < worst[factor] < 1e-2  # eq. 10.25: a bounded, forced error


def test_computed_torque_on_the_mujoco_stand(move: Polynomial) -> None:
    """The same law on MuJoCo's rigid plant (joint damping, implicitfast integrator)."""
    plant = JimiPlant.generated(scenario=SCENARIO)
    gains = PdGains.critically_damped(30.0)
    dt = float(plant.model.opt.timestep)
    worst = {}
    for factor in (1.0, 1.2):
        plant.reset()
        model = StandLeg.build(scenario=SCENARIO, model_error=factor)
        errors = []
        for k in range(1200):
            q, v = plant.state()
            plant.set_joint_torques(computed_torque(gains, model, move.sample(k * dt), q, v))
            plant.step()
            errors.append(np.linalg.norm(plant.state()[0] - move.sample((k + 1) * dt).position))
        worst[factor] = max(errors)
    assert worst[1.0] < 5e-4
    assert 3 * worst[1.0] < worst[1.2] < 1e-2
    assert plant.warnings() == {}


def test_the_five_pd_variants_rank_as_the_direct_drive_arm_study(
    plant: StandLeg, move: Polynomial
) -> None:
    gains = PdGains.make([30.0, 8.0], [1.5, 0.4])
    rms, final = {}, {}
    for variant in PdVariant:
        errors = simulate(
            plant, move, lambda r, q, v, var=variant: pd_torque(var, gains, plant, r, q, v), 1.3
        )
        rms[variant] = float(np.sqrt(np.mean(errors**2)))
        final[variant] = float(errors[-1])
    # Full-dynamics feedforward is best by far; adding the velocity reference beats position
    # reference alone; the gravity term removes the hold error the plain laws keep.
    assert rms[PdVariant.FULL_DYNAMICS] < rms[PdVariant.VELOCITY_GRAVITY] / 20
    assert rms[PdVariant.VELOCITY_GRAVITY] < rms[PdVariant.VELOCITY]
    assert rms[PdVariant.VELOCITY] < min(rms[PdVariant.POSITION], rms[PdVariant.POSITION_GRAVITY])
    for plain, gravity in (
        (PdVariant.POSITION, PdVariant.POSITION_GRAVITY),
        (PdVariant.VELOCITY, PdVariant.VELOCITY_GRAVITY),
    ):
        assert final[gravity] < final[plain] / 10
    assert max(rms, key=rms.__getitem__) in (PdVariant.POSITION, PdVariant.POSITION_GRAVITY)


def test_feedforward_uses_the_desired_trajectory_only(plant: StandLeg, move: Polynomial) -> None:
    ref = move.sample(0.3)
    ff = feedforward_torque(plant, ref)
    expected = (
        plant.mass_matrix(ref.position) @ ref.acceleration
        + plant.coriolis_v(ref.position, ref.velocity)
        + plant.gravity(ref.position)
        + plant.damping * ref.velocity
    )
    np.testing.assert_allclose(ff, expected, atol=1e-12)
    gains = PdGains.make(10.0, 1.0)
    q, v = ref.position + 0.01, ref.velocity - 0.1
    np.testing.assert_allclose(
        feedforward_control(gains, plant, ref, q, v), ff + 10.0 * -0.01 + 1.0 * 0.1, atol=1e-12
    )


def test_model_error_scales_every_model_term() -> None:
    base = StandLeg.build(scenario=SCENARIO)
    heavy = StandLeg(JimiDynamics(scaled_description(jimi_description(), 1.2), SCENARIO))
    q, v = np.array([-0.3, 1.1]), np.array([0.7, -1.3])
    np.testing.assert_allclose(heavy.mass_matrix(q), 1.2 * base.mass_matrix(q), rtol=1e-12)
    np.testing.assert_allclose(heavy.gravity(q), 1.2 * base.gravity(q), rtol=1e-12)
    np.testing.assert_allclose(heavy.coriolis_v(q, v), 1.2 * base.coriolis_v(q, v), rtol=1e-12)
    with pytest.raises(ControlError, match="model error"):
        scaled_description(jimi_description(), 0.0)
    with pytest.raises(ControlError, match="STAND"):
        StandLeg(JimiDynamics())
    with pytest.raises(ControlError, match="q and v"):
        computed_torque(
            PdGains.make(1.0, 1.0),
            base,
            TrajectorySample(0.0, np.zeros(2), np.zeros(2), np.zeros(2)),
            np.zeros(3),
            np.zeros(3),
        )
