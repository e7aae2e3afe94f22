"""Cartesian control of the foot on the stand: convergence, operational-space dynamics and the
straight-leg singularity."""

from __future__ import annotations

import numpy as np
import pytest

from backend.control import ControlError, StandLeg, mat2, quintic
from backend.control.cartesian import (
    damped_inverse,
    inverse_jacobian_control,
    inverse_kinematics,
    joint_reference,
    operational_space,
    operational_space_control,
    resolved_acceleration,
    resolved_rate,
    resolved_rate_control,
    transpose_jacobian_control,
)
from backend.control.joint import PdGains
from tests.control_rig import DT_S, RigidLeg, free_leg, hold


@pytest.fixture(scope="module")
def leg() -> StandLeg:
    return free_leg()


def test_float_2x2_arithmetic_matches_numpy() -> None:
    rng = np.random.default_rng(5)
    a, b, x = rng.normal(size=(2, 2)), rng.normal(size=(2, 2)), rng.normal(size=2)
    fa, fb, fx = mat2.m2(a), mat2.m2(b), mat2.v2(x)
    np.testing.assert_allclose(mat2.mul(fa, fb), a @ b, atol=1e-15)
    np.testing.assert_allclose(mat2.mul_t(fa, fb), a @ b.T, atol=1e-15)
    np.testing.assert_allclose(mat2.apply(fa, fx), a @ x, atol=1e-15)
    np.testing.assert_allclose(mat2.apply_t(fa, fx), a.T @ x, atol=1e-15)
    np.testing.assert_allclose(mat2.inverse(fa), np.linalg.inv(a), rtol=1e-12)
    assert mat2.det(fa) == pytest.approx(np.linalg.det(a), rel=1e-12)
    buf = mat2.array(fa, fx)
    np.testing.assert_allclose(buf, [*a.ravel(), *x], atol=0.0)
    assert not buf.flags.writeable
    with pytest.raises(ControlError, match="singular"):
        mat2.inverse(((1.0, 2.0), (2.0, 4.0)))
    with pytest.raises(ControlError, match="2 numbers"):
        mat2.v2(np.zeros(3))
    with pytest.raises(ControlError, match="2 x 2"):
        mat2.m2(np.zeros(2))


def test_leg_terms_of_one_pass_match_the_separate_queries(leg: StandLeg) -> None:
    """The tick's single pinocchio pass gives what eight separate queries give, read-only."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = np.array([rng.uniform(-1.2, 1.2), rng.uniform(0.3, 2.4)])
        v = rng.normal(size=2)
        t = leg.terms(q, v)
        np.testing.assert_allclose(t.mass_matrix, leg.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(t.coriolis_v, leg.coriolis_v(q, v), atol=1e-12)
        np.testing.assert_allclose(t.gravity, leg.gravity(q), atol=1e-12)
        np.testing.assert_allclose(t.friction, leg.friction(v), atol=1e-15)
        np.testing.assert_allclose(t.foot, leg.foot(q), atol=1e-15)
        np.testing.assert_allclose(t.jacobian, leg.jacobian(q), atol=1e-15)
        np.testing.assert_allclose(t.jdot_v, leg.jdot_v(q, v), atol=1e-12)
        np.testing.assert_allclose(t.foot_velocity, leg.jacobian(q) @ v, atol=1e-15)
        for name in ("mass_matrix", "gravity", "jacobian", "foot_velocity"):
            with pytest.raises(ValueError, match="read-only"):
                getattr(t, name)[0] = 1.0


def test_resolved_rate_converges_to_a_foot_target(leg: StandLeg) -> None:
    q = np.array(leg.dynamics.home())
    target = leg.foot(q) + np.array([0.12, 0.08])
    ref = hold(target)
    for _ in range(1500):
        cmd = resolved_rate(leg, 5.0, ref, q)
        assert not cmd.near_singular
        q = q + cmd.joint_velocity * DT_S
    assert np.linalg.norm(leg.foot(q) - target) < 1e-4


def test_resolved_rate_servo_tracks_a_cartesian_line_on_the_rigid_leg(leg: StandLeg) -> None:
    """RMRC's rates through a joint rate servo on the rigid model: 10 cm in 1 s within 1 mm.

    At rest on the commanded rate and position the servo leaves only g(q) + b qd_cmd.
    """
    plant = RigidLeg(leg)
    gains = PdGains.make([60.0, 15.0], [2.0, 0.5])
    q, v = np.array(leg.dynamics.home()), np.zeros(2)
    x0 = leg.foot(q)
    path = quintic(x0, x0 + np.array([0.10, 0.0]), 1.0)
    q_cmd, worst = q.copy(), 0.0
    for k in range(1200):
        tau, rate = resolved_rate_control(leg, 20.0, gains, path.sample(k * DT_S), q, v, q_cmd)
        assert not rate.near_singular
        q_cmd = q_cmd + rate.joint_velocity * DT_S
        q, v = plant.step(q, v, tau)
        worst = max(
            worst, float(np.linalg.norm(leg.foot(q) - path.sample((k + 1) * DT_S).position))
        )
    assert worst < 1e-3
    ref = path.sample(0.5)
    qd_cmd = resolved_rate(leg, 20.0, ref, q).joint_velocity
    tau, _ = resolved_rate_control(leg, 20.0, gains, ref, q, qd_cmd, q)
    np.testing.assert_allclose(tau, leg.gravity(q) + leg.damping * qd_cmd, atol=1e-9)


def test_transpose_and_inverse_jacobian_schemes_converge(leg: StandLeg) -> None:
    q0 = np.array(leg.dynamics.home())
    target = leg.foot(q0) + np.array([-0.10, 0.06])
    ref = hold(target)
    plant = RigidLeg(leg)
    q, v = plant.run(
        lambda t, q, v: transpose_jacobian_control(leg, 800.0, 40.0, ref, q, v), q0, 2000
    )
    assert np.linalg.norm(leg.foot(q) - target) < 1e-4 and np.abs(v).max() < 1e-2
    gains = PdGains.make([40.0, 10.0], [2.0, 0.5])
    q, v = plant.run(lambda t, q, v: inverse_jacobian_control(leg, gains, ref, q, v), q0, 2000)
    assert np.linalg.norm(leg.foot(q) - target) < 1e-4


def test_resolved_acceleration_and_operational_space_track_a_cartesian_quintic(
    leg: StandLeg,
) -> None:
    q0 = np.array(leg.dynamics.home())
    x0 = leg.foot(q0)
    path = quintic(x0, x0 + np.array([0.15, 0.10]), 0.6)
    for law in (resolved_acceleration, operational_space_control):
        worst = 0.0
        plant = RigidLeg(leg)
        q, v = q0.copy(), np.zeros(2)
        for k in range(800):
            q, v = plant.step(q, v, law(leg, 900.0, 60.0, path.sample(k * DT_S), q, v))
            worst = max(
                worst, float(np.linalg.norm(leg.foot(q) - path.sample((k + 1) * DT_S).position))
            )
        assert worst < 2e-4, law.__name__


def test_operational_space_dynamics(leg: StandLeg) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = np.array([rng.uniform(-1.2, 1.2), rng.uniform(0.3, 2.4)])
        v = rng.normal(size=2)
        ops = operational_space(leg, q, v)
        m_x = ops.mass_matrix
        np.testing.assert_allclose(m_x, m_x.T, atol=1e-12)
        assert np.linalg.eigvalsh(m_x).min() > 0.0
        jac, mass = leg.jacobian(q), leg.mass_matrix(q)
        np.testing.assert_allclose(
            m_x, np.linalg.inv(jac @ np.linalg.solve(mass, jac.T)), rtol=1e-9
        )
        jinv = np.linalg.inv(jac)
        np.testing.assert_allclose(m_x, jinv.T @ mass @ jinv, rtol=1e-9)
        # F = M_x xdd + V_x + G_x is J^-T (M qdd + C v + g) for any qdd, xdd = J qdd + Jdot v.
        qdd = rng.normal(size=2)
        xdd = jac @ qdd + leg.jdot_v(q, v)
        force = m_x @ xdd + ops.velocity_forces + ops.gravity
        np.testing.assert_allclose(jac.T @ force, leg.inverse_dynamics(q, v, qdd), atol=1e-9)


def test_cartesian_reference_converts_to_joints(leg: StandLeg) -> None:
    q0 = np.array(leg.dynamics.home())
    x0 = leg.foot(q0)
    path = quintic(x0, x0 + np.array([0.1, -0.05]), 0.5)
    ref = path.sample(0.2)
    joint = joint_reference(leg, ref, q0)
    np.testing.assert_allclose(leg.foot(joint.position), ref.position, atol=1e-9)
    np.testing.assert_allclose(
        leg.jacobian(joint.position) @ joint.velocity, ref.velocity, atol=1e-9
    )
    xdd = leg.jacobian(joint.position) @ joint.acceleration + leg.jdot_v(
        joint.position, joint.velocity
    )
    np.testing.assert_allclose(xdd, ref.acceleration, atol=1e-9)
    with pytest.raises(ControlError, match="not reached"):
        inverse_kinematics(leg, x0 + np.array([0.0, -2.0]), q0)


def test_straight_leg_is_flagged_damped_or_refused(leg: StandLeg) -> None:
    straight = np.array([0.1, 1e-4])
    inv = damped_inverse(leg, straight)
    assert inv.near_singular and inv.damping_m2 > 0.0
    assert np.isfinite(inv.inverse).all() and np.abs(inv.inverse).max() < 1e3
    with pytest.raises(ControlError, match="singular"):
        damped_inverse(leg, straight, strict=True)
    assert resolved_rate(leg, 1.0, hold(leg.foot(straight) + 0.01), straight).near_singular
    assert operational_space(leg, straight, np.zeros(2)).near_singular
    bent = damped_inverse(leg, np.array([0.1, 1.0]))
    assert not bent.near_singular
    np.testing.assert_allclose(bent.inverse, np.linalg.inv(leg.jacobian([0.1, 1.0])), atol=1e-12)
    # The transpose scheme needs no inverse: defined at the singularity too.
    assert np.isfinite(
        transpose_jacobian_control(leg, 100.0, 5.0, hold(leg.foot(straight)), straight, np.zeros(2))
    ).all()
