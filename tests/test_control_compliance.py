"""Compliance and force control of the foot: stiffness, impedance, explicit force control
against a spring environment, and hybrid position/force control on MuJoCo's stand."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.control import ControlError, StandLeg, quintic
from backend.control.compliance import (
    ConstraintFrame,
    ForceGains,
    ForceState,
    HybridGains,
    Impedance,
    StiffnessEstimate,
    contact_jacobian,
    coulomb_friction,
    explicit_force_control,
    hybrid_control,
    impedance_control,
    spring_lag_compensation,
    stiffness_control,
)
from backend.control.controllers import ControllerOptions
from backend.robot import Mount, Scenario
from sim.jimi_plant import JimiPlant
from tests.control_rig import DT_S, RigidLeg, free_leg, hold


@pytest.fixture(scope="module")
def leg() -> StandLeg:
    return free_leg()


def test_active_stiffness_makes_the_foot_a_spring(leg: StandLeg) -> None:
    q0 = np.array(leg.dynamics.home())
    target = leg.foot(q0)
    stiffness = np.diag([2000.0, 4000.0])
    push = np.array([10.0, -20.0])  # external force on the foot
    q, _ = RigidLeg(leg).run(
        lambda t, q, v: (
            stiffness_control(leg, stiffness, 60.0, target, q, v) + leg.jacobian(q).T @ push
        ),
        q0,
        3000,
    )
    np.testing.assert_allclose(leg.foot(q) - target, np.linalg.solve(stiffness, push), atol=2e-5)


def test_impedance_control_imposes_the_desired_dynamics(leg: StandLeg) -> None:
    imp = Impedance.make(2.0, [80.0, 60.0], [3000.0, 1500.0])
    q, v = np.array([-0.4, 1.3]), np.array([0.5, -0.8])
    ref = hold(leg.foot(q) + np.array([0.01, -0.02]))
    push = np.array([5.0, 12.0])
    tau = impedance_control(leg, imp, ref, push, q, v) + leg.jacobian(q).T @ push
    qdd = RigidLeg(leg).acceleration(q, v, tau)
    xdd = leg.jacobian(q) @ qdd + leg.jdot_v(q, v)
    e, ed = leg.foot(q) - ref.position, leg.jacobian(q) @ v
    # M_d e'' + B_d e' + K_d e = f exactly, the model being exact.
    np.testing.assert_allclose(
        imp.mass @ xdd + imp.damping @ ed + imp.stiffness @ e, push, atol=1e-8
    )
    with pytest.raises(ControlError, match="invertible"):
        Impedance.make(0.0, 1.0, 1.0)


def test_an_impedance_changed_by_replace_is_the_one_made_so(leg: StandLeg) -> None:
    imp = Impedance.make(2.0, [80.0, 60.0], [3000.0, 1500.0])
    changed = replace(imp, mass=[[3.0, 0.5], [0.5, 1.5]], damping=40.0, stiffness=[800.0, 200.0])
    made = Impedance.make([[3.0, 0.5], [0.5, 1.5]], 40.0, [800.0, 200.0])
    for name in ("mass_inverse", "damping2", "stiffness2"):
        assert getattr(changed, name) == getattr(made, name) != getattr(imp, name)
    q, v = np.array([-0.4, 1.3]), np.array([0.5, -0.8])
    ref, push = hold(leg.foot(q) + np.array([0.01, -0.02])), np.array([5.0, 12.0])
    np.testing.assert_array_equal(
        impedance_control(leg, changed, ref, push, q, v),
        impedance_control(leg, made, ref, push, q, v),
    )
    with pytest.raises(ControlError, match="invertible"):
        replace(imp, mass=0.0)
    with pytest.raises(ControlError, match="stiffness must be"):
        replace(imp, stiffness=[1.0, 2.0, 3.0])


def test_stiffness_estimate_converges_online() -> None:
    est = StiffnessEstimate(1e4)
    k_true, surface = 6e4, 0.0
    for k in range(200):
        x = -1e-3 * (1.0 + np.sin(0.05 * k))  # pressing in and out
        est = est.update(k_true * (surface - x) + 3.0, x)
    assert est.stiffness_n_per_m == pytest.approx(k_true, rel=1e-3)


def test_explicit_force_control_against_a_spring_environment(leg: StandLeg) -> None:
    """The foot presses a spring plate (k_e = 5e4 N/m, lightly damped) under the hip.

    The controller starts with a stiffness guess five times too low and learns it online.
    """
    plant = RigidLeg(leg)
    q, v = np.array(leg.dynamics.home()), np.zeros(2)
    surface_z, k_e, b_e = float(leg.foot(q)[1]), 5e4, 50.0
    gains = ForceGains(kp_per_s2=10000.0, ki_per_s3=300000.0, kv_per_s=200.0)
    state = ForceState.start(1e4)
    desired = np.array([0.0, 40.0])
    history = []
    for _ in range(1500):
        x, xd = leg.foot(q), leg.jacobian(q) @ v
        depth = surface_z - x[1]
        fz = max(k_e * depth - b_e * xd[1], 0.0) if depth > 0.0 else 0.0
        force = np.array([0.0, fz])  # frictionless plate
        out = explicit_force_control(leg, gains, desired, force, state, q, v, DT_S)
        state = out.state
        q, v = plant.step(q, v, out.tau_nm + leg.jacobian(q).T @ force)
        history.append(fz)
    assert abs(history[-1] - 40.0) < 0.4  # within 1 %
    assert np.abs(np.array(history[-500:]) - 40.0).max() < 0.4
    # The plate's damping leaks into the force increments the estimate fits (df = -k dx only
    # for a pure spring): it lands within a quarter, enough for the gain it scales.
    assert state.estimates[1].stiffness_n_per_m == pytest.approx(k_e, rel=0.25)


def test_explicit_force_control_on_the_mujoco_force_plate() -> None:
    """Both axes force-controlled on MuJoCo's plate: 60 N down, then a step to (5, 90) N."""
    scenario = Scenario(Mount.STAND)
    plant = JimiPlant.generated(scenario=scenario)
    leg = StandLeg.build(scenario=scenario)
    gains = ForceGains(22500.0, 1e6, 300.0)
    state = ForceState.start(2e4)
    dt = float(plant.model.opt.timestep)
    errors = []
    for k in range(1500):
        desired = np.array([0.0, 60.0]) if k < 750 else np.array([5.0, 90.0])
        q, v = plant.state()
        contact = plant.foot_contact_force_world()[[0, 2]]
        out = explicit_force_control(leg, gains, desired, contact, state, q, v, dt)
        state = out.state
        plant.set_joint_torques(out.tau_nm)
        plant.step()
        errors.append(plant.foot_contact_force_world()[[0, 2]] - desired)
    err = np.abs(np.array(errors))
    assert err[300:750].max() < 0.6  # 1 % of 60 N
    assert err[1100:].max() < 0.9  # 1 % of 90 N
    assert plant.warnings() == {}


def test_hybrid_control_on_the_mujoco_stand_holds_force_and_tracks_position() -> None:
    """Foot on MuJoCo's force plate: x position-controlled (S), z force-controlled (S').

    The plate's friction is lowered to 0.2 in this copy of the model: the hybrid law treats
    the tangential axis as free (the notes' natural constraint f_t = 0) and cancels the
    measured friction where it acts, at the sphere's lowest point; with the default
    coefficient 1.0 the foot sticks, slips and briefly leaves the plate.
    """
    scenario = Scenario(Mount.STAND)
    plant = JimiPlant.generated(scenario=scenario)
    plant.model.geom_friction[:, 0] = np.minimum(plant.model.geom_friction[:, 0], 0.2)
    leg = StandLeg.build(scenario=scenario)
    q, _ = plant.state()
    x0 = leg.foot(q)
    path = quintic(x0, x0 + np.array([0.06, 0.0]), 1.0, t0_s=0.5)
    gains = HybridGains(
        np.array([10000.0, 0.0]), np.array([200.0, 0.0]), ForceGains(22500.0, 1e6, 300.0)
    )
    frame = ConstraintFrame.make(0.0, (True, False))
    np.testing.assert_allclose(frame.force_selection, np.diag([0.0, 1.0]))
    state = ForceState.start(2e4)  # a poor stiffness guess, learnt online
    desired_fz = 60.0
    dt = float(plant.model.opt.timestep)
    force_errors, position_errors = [], []
    for k in range(2000):
        q, v = plant.state()
        contact = plant.foot_contact_force_world()[[0, 2]]
        ref = path.sample(k * dt)
        out = hybrid_control(leg, gains, frame, ref, [0.0, desired_fz], contact, state, q, v, dt)
        state = out.state
        plant.set_joint_torques(out.tau_nm)
        plant.step()
        if k * dt > 0.3:  # after the initial loading of the plate
            force_errors.append(plant.foot_contact_force_world()[2] - desired_fz)
            position_errors.append(
                leg.foot(plant.state()[0])[0] - path.sample((k + 1) * dt).position[0]
            )
    assert np.abs(force_errors).max() < 0.02 * desired_fz  # within 2 % while sliding
    assert np.abs(position_errors).max() < 5e-4
    assert state.estimates[1].stiffness_n_per_m > 4e4  # learnt from the 2e4 guess
    assert plant.warnings() == {}


def test_force_gains_and_frames_are_validated(leg: StandLeg) -> None:
    with pytest.raises(ControlError, match="kp_per_s2"):
        ForceGains(-1.0, 0.0, 0.0)
    with pytest.raises(ControlError, match="angle"):
        ConstraintFrame.make(float("nan"), (True, False))
    with pytest.raises(ControlError, match="contact offset"):
        contact_jacobian(leg, np.zeros(2), (0.0,))


def test_contact_jacobian_is_the_shank_point_velocity(leg: StandLeg) -> None:
    q, v = np.array([-0.3, 1.2]), np.array([0.8, -0.5])
    offset = np.array([0.0, -0.02])
    eps = 1e-7
    # The shank point at the offset moves with the shank: finite differences of its position.
    rot = np.array(leg.dynamics.world_M_foot(leg.dynamics.create_data(), q))[:3, :3]
    body_offset = rot.T @ np.array([offset[0], 0.0, offset[1]])

    def point(qq: np.ndarray) -> np.ndarray:
        m = np.array(leg.dynamics.world_M_foot(leg.dynamics.create_data(), qq))
        return (m[:3, 3] + m[:3, :3] @ body_offset)[[0, 2]]

    numeric = (point(q + eps * v) - point(q - eps * v)) / (2 * eps)
    np.testing.assert_allclose(contact_jacobian(leg, q, offset) @ v, numeric, atol=1e-7)


def test_coulomb_friction_opposes_the_sliding_velocity() -> None:
    f = coulomb_friction(0.5, 40.0, [1.0, -1.0, 0.0])
    np.testing.assert_allclose(f, [-20.0, 20.0, 0.0], atol=1e-9)  # full value well above v_s
    slow = coulomb_friction(0.5, 40.0, [0.002])  # a tenth of the slide speed: a smooth sign
    assert -20.0 < float(slow[0]) < -1.0
    np.testing.assert_allclose(coulomb_friction(0.5, -5.0, [1.0]), [0.0])  # no contact
    with pytest.raises(ControlError, match="friction coefficient"):
        coulomb_friction(-0.1, 40.0, [1.0])
    with pytest.raises(ControlError, match="slide speed"):
        coulomb_friction(0.5, 40.0, [1.0], slide_speed_m_s=0.0)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "0.5"])
def test_a_bad_friction_coefficient_gets_one_message_wherever_it_is_given(
    leg: StandLeg, bad: object
) -> None:
    """The Coulomb model, the hybrid law and the controller options say the same thing."""
    allowed = "must be a finite number >= 0"
    with pytest.raises(ControlError, match=f"friction coefficient {allowed}"):
        coulomb_friction(bad, 40.0, [1.0])  # type: ignore[arg-type]
    q, v = leg.dynamics.home(), np.zeros(2)
    gains = HybridGains(np.ones(2), np.ones(2), ForceGains(1.0, 0.0, 1.0))
    frame = ConstraintFrame.make(0.0, (True, False))
    ref = quintic(leg.foot(q), leg.foot(q), 1.0).sample(0.0)
    with pytest.raises(ControlError, match=f"friction coefficient {allowed}"):
        hybrid_control(
            leg, gains, frame, ref, (0.0, 40.0), (0.0, 40.0), ForceState.start(), q, v, 1e-3,
            friction=bad,  # type: ignore[arg-type]
        )  # fmt: skip
    with pytest.raises(ControlError, match=f"plate_friction {allowed}"):
        ControllerOptions(plate_friction=bad)  # type: ignore[arg-type]


def test_the_knee_takes_the_hips_pending_share_of_the_normal_force() -> None:
    """Quasi-static plate force f = J_c^-T (b - tau_e): with the hip's spring behind its command,
    the knee's new command gives the normal force the original command asked for."""
    jac_c = ((0.31, 0.12), (-0.05, 0.22))
    a = np.linalg.inv(np.array(jac_c).T)
    b = np.array([1.5, -0.7])
    tau, spring = (-16.8, -10.7), (-8.5, -10.7)  # the hip 8.3 Nm behind, the knee on time
    hip, knee = spring_lag_compensation(tau, spring, jac_c, lead_gain=0.0)
    assert hip == tau[0]
    wanted = (a @ (b - np.array(tau)))[1]
    assert (a @ (b - np.array([spring[0], knee])))[1] == pytest.approx(wanted, abs=1e-12)
    assert knee != pytest.approx(tau[1])  # a real correction, not the command as it was
    # The lead: once more the knee's own torque error on top.
    led = spring_lag_compensation(tau, (spring[0], -9.7), jac_c, lead_gain=1.0)[1]
    plain = spring_lag_compensation(tau, (spring[0], -9.7), jac_c, lead_gain=0.0)[1]
    assert led - (-9.7) == pytest.approx(2.0 * (plain - (-9.7)))
    # Springs on time: nothing to share.
    assert spring_lag_compensation(tau, tau, jac_c) == pytest.approx(tau)


def test_a_rotated_constraint_frame_gives_the_same_law_as_the_world_aligned_one(
    leg: StandLeg,
) -> None:
    """{C} turned by 90 degrees with its x the force axis is the world's z force axis and x
    position axis again: the rotated path of the tick (the aligned one skips the rotations)
    must give the same torques, force errors and memory."""
    q = leg.dynamics.home()
    v = np.array([0.3, -0.4])
    x0 = leg.foot(q)
    ref = quintic(x0, x0 + np.array([0.05, 0.0]), 1.0).sample(0.4)
    force = ForceGains(400.0, 2000.0, 40.0)
    state = ForceState.start(2e4)
    kw = {"contact_offset_m": (0.0, -0.02), "friction": 0.8}
    world = hybrid_control(
        leg, HybridGains(np.array([900.0, 0.0]), np.array([60.0, 0.0]), force),
        ConstraintFrame.make(0.0, (True, False)), ref, (0.0, 40.0), (3.0, 37.0), state, q, v,
        1e-3, **kw,  # type: ignore[arg-type]
    )  # fmt: skip
    turned = hybrid_control(
        leg, HybridGains(np.array([0.0, 900.0]), np.array([0.0, 60.0]), force),
        ConstraintFrame.make(np.pi / 2, (False, True)), ref, (40.0, 0.0), (3.0, 37.0), state, q,
        v, 1e-3, **kw,  # type: ignore[arg-type]
    )  # fmt: skip
    assert np.abs(world.tau_nm).max() > 1.0
    np.testing.assert_allclose(turned.tau_nm, world.tau_nm, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(turned.force_error_n, world.force_error_n[::-1], atol=1e-9)
    np.testing.assert_allclose(turned.state.integral_ns, world.state.integral_ns[::-1], atol=1e-12)
