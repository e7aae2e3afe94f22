"""Stance and flight inverse dynamics, checked against pinocchio's RNEA and against MuJoCo."""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from backend.robot.dynamics import JimiDynamics
from backend.robot.errors import RobotModelError
from backend.robot.inverse_dynamics import (
    PLANAR_ROWS,
    SEED_D_J,
    SEED_J_F,
    flight_inverse_dynamics,
    seed_coordinates,
    seed_velocity_jacobian,
    stance_inverse_dynamics,
)
from backend.robot.mjcf import robot_mjcf
from backend.robot.scenario import Mount, Scenario
from sim.jimi_plant import JimiPlant

ROWS = list(PLANAR_ROWS)


def _stance_states(dyn: JimiDynamics, n: int, seed: int) -> Iterator[tuple[np.ndarray, ...]]:
    """Bent-leg states around home with the foot at rest (v in the null space of J_foot)."""
    rng = np.random.default_rng(seed)
    data = dyn.create_data()
    for _ in range(n):
        q = np.array(dyn.home()) + rng.uniform(-0.3, 0.3, dyn.nv)
        jac = dyn.world_J_foot(data, q)[ROWS]
        v = rng.uniform(-2.0, 2.0, dyn.nv)
        v -= np.linalg.pinv(jac) @ (jac @ v)
        grf = np.array([rng.uniform(-60.0, 60.0), rng.uniform(0.0, 250.0)])
        yield q, v, grf


@pytest.mark.parametrize("mount", list(Mount), ids=lambda m: m.value)
def test_stance_solution_satisfies_the_equations_of_motion(mount: Mount) -> None:
    dyn = JimiDynamics(scenario=Scenario(mount))
    data = dyn.create_data()
    for q, v, grf in _stance_states(dyn, 200, 0):
        sol = stance_inverse_dynamics(dyn, data, q, v, grf)
        assert sol.residual < 1e-10
        np.testing.assert_array_equal(sol.grf_n, grf)
        jac = dyn.world_J_foot(data, q)[ROWS]
        # Independent check: RNEA of the solved accelerations equals actuation plus GRF.
        tau_gen = dyn.inverse_dynamics(data, q, v, sol.qdd)
        np.testing.assert_allclose(tau_gen, dyn.selection @ sol.tau_nm + jac.T @ grf, atol=1e-9)
        foot_acc = jac @ sol.qdd + dyn.world_Jdot_v_foot(data, q, v)[ROWS]
        np.testing.assert_allclose(foot_acc, 0.0, atol=1e-9)


def test_stance_torques_give_the_desired_grf_in_mujoco() -> None:
    """MuJoCo, foot free in the air: torques plus the desired GRF keep the foot still (exact)."""
    dyn = JimiDynamics()
    data = dyn.create_data()
    plant = JimiPlant.generated(scenario=Scenario())
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    foot_body = plant.model.body("shank").id
    for q, v, grf in _stance_states(dyn, 100, 1):
        sol = stance_inverse_dynamics(dyn, data, q, v, grf, tau_passive=-plant_damping(plant) * v)
        plant.set_state(q, v)
        # Torques as generalized forces: the motors would clamp them at 65 Nm.
        _, applied = plant.state_map.to_mujoco(q, dyn.selection @ sol.tau_nm)
        plant.data.qfrc_applied[:] = applied
        force = np.array([grf[0], 0.0, grf[1]])
        mujoco.mj_applyFT(
            plant.model,
            plant.data,
            force,
            np.zeros(3),
            plant.data.site("foot").xpos,
            foot_body,
            plant.data.qfrc_applied,
        )
        mujoco.mj_forward(plant.model, plant.data)
        qacc = plant.data.qacc[plant.state_map.dof_index]
        np.testing.assert_allclose(qacc, sol.qdd, rtol=0, atol=1e-9 * np.abs(sol.qdd).max())
        foot_acc = plant.world_J_foot() @ qacc + plant.world_Jdot_v_foot()
        np.testing.assert_allclose(foot_acc, 0.0, atol=1e-9)


def plant_damping(plant: JimiPlant) -> np.ndarray:
    """Joint damping of the plant in pinocchio's order (MuJoCo's passive force is -b v)."""
    return np.array(plant.model.dof_damping[plant.state_map.dof_index])


def _pinned_plant(dyn: JimiDynamics, q: np.ndarray) -> JimiPlant:
    """MuJoCo robot (no floor) whose foot is pinned where it is at q by a stiff connect."""
    data = dyn.create_data()
    anchor = " ".join(repr(float(x)) for x in dyn.world_p_foot(data, q))
    xml = robot_mjcf(dyn.description, dyn.scenario)
    xml = xml.replace("<worldbody>", f'<worldbody>\n    <site name="pin" pos="{anchor}" />', 1)
    # Nearly hard: the constraint force of a soft constraint falls short by about (1 - d).
    pin_eq = (
        '<equality><connect site1="foot" site2="pin" solimp="0.99999 0.99999 0.001" /></equality>'
    )
    xml = xml.replace("</mujoco>", pin_eq + "\n</mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return JimiPlant(model, dyn.scenario)


def test_stance_torques_on_a_pinned_foot_produce_the_desired_grf() -> None:
    dyn = JimiDynamics()
    data = dyn.create_data()
    for q, v, grf in _stance_states(dyn, 20, 2):
        sol = stance_inverse_dynamics(dyn, data, q, v, grf, tau_passive=None)
        plant = _pinned_plant(dyn, q)
        plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_DAMPER
        plant.set_state(q, v)
        _, applied = plant.state_map.to_mujoco(q, dyn.selection @ sol.tau_nm)
        plant.data.qfrc_applied[:] = applied
        mujoco.mj_forward(plant.model, plant.data)
        # The pin's generalized force is J_foot^T f: recover f, the force on the foot.
        jac = plant.world_J_foot()
        qfrc = plant.data.qfrc_constraint[plant.state_map.dof_index]
        f = np.linalg.lstsq(jac.T, qfrc, rcond=None)[0]
        np.testing.assert_allclose(f[ROWS], grf, rtol=0, atol=1e-3 * np.abs(grf).max() + 1e-6)


@pytest.mark.parametrize("mount", list(Mount), ids=lambda m: m.value)
def test_flight_torques_give_the_desired_foot_acceleration_in_mujoco(mount: Mount) -> None:
    scenario = Scenario(mount)
    dyn = JimiDynamics(scenario=scenario)
    data = dyn.create_data()
    plant = JimiPlant.generated(scenario=scenario)
    plant.model.opt.disableflags |= (
        mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    )
    rng = np.random.default_rng(3)
    damping = plant_damping(plant)
    for _ in range(100):
        q = np.array(dyn.home()) + rng.uniform(-0.4, 0.4, dyn.nv)
        v = rng.uniform(-3.0, 3.0, dyn.nv)
        acc = rng.uniform(-30.0, 30.0, 2)
        sol = flight_inverse_dynamics(dyn, data, q, v, acc, tau_passive=-damping * v)
        assert sol.residual < 1e-9
        plant.set_state(q, v)
        _, applied = plant.state_map.to_mujoco(q, dyn.selection @ sol.tau_nm)
        plant.data.qfrc_applied[:] = applied
        mujoco.mj_forward(plant.model, plant.data)
        qacc = plant.data.qacc[plant.state_map.dof_index]
        foot_acc = plant.world_J_foot() @ qacc + plant.world_Jdot_v_foot()
        np.testing.assert_allclose(foot_acc[ROWS], acc, rtol=0, atol=1e-9 * np.abs(acc).max())
        np.testing.assert_allclose(qacc, sol.qdd, rtol=0, atol=1e-9 * np.abs(sol.qdd).max())


def test_seed_torque_and_force_maps_are_ours_in_disguise() -> None:
    """P^T D_j = [S_knee, S_hip] and P^T J_f = J_foot^T, with P = d q_seed / d q."""
    dyn = JimiDynamics()
    data = dyn.create_data()
    rng = np.random.default_rng(4)
    s = dyn.selection
    for _ in range(50):
        q = rng.uniform(-2.0, 2.0, 5)
        p = seed_velocity_jacobian(dyn, data, q)
        np.testing.assert_array_equal(p.T @ SEED_D_J, s[:, ::-1])
        np.testing.assert_allclose(p.T @ SEED_J_F, dyn.world_J_foot(data, q)[ROWS].T, atol=1e-15)
        # P is the derivative of seed_coordinates.
        v = rng.uniform(-1.0, 1.0, 5)
        eps = 1e-6
        diff = seed_coordinates(dyn, data, q + eps * v) - seed_coordinates(dyn, data, q - eps * v)
        np.testing.assert_allclose(diff / (2 * eps), p @ v, atol=1e-8)
    qs = seed_coordinates(dyn, data, [0.1, 0.7, 0.2, -0.3, 0.5])
    # Knee and hip angles in the seed's terms: theta_t - theta_s and theta_b - theta_t.
    assert qs[1] - qs[0] == pytest.approx(0.5) and qs[2] - qs[1] == pytest.approx(-0.3)


def test_stretched_leg_and_bad_inputs_are_refused() -> None:
    dyn = JimiDynamics()
    data = dyn.create_data()
    straight = np.array([0.0, 0.69, 0.0, 0.0, 0.0])
    with pytest.raises(RobotModelError, match="singular"):
        stance_inverse_dynamics(dyn, data, straight, np.zeros(5), [0.0, 100.0])
    with pytest.raises(RobotModelError, match="singular"):
        flight_inverse_dynamics(dyn, data, straight, np.zeros(5), [0.0, 0.0])
    home, zero = dyn.home(), np.zeros(5)
    with pytest.raises(RobotModelError, match="grf_desired_n"):
        stance_inverse_dynamics(dyn, data, home, zero, [0.0, 1.0, 2.0])
    with pytest.raises(RobotModelError, match="foot_acc_desired"):
        flight_inverse_dynamics(dyn, data, home, zero, [np.nan, 0.0])
    with pytest.raises(RobotModelError, match="tau_passive"):
        stance_inverse_dynamics(dyn, data, home, zero, [0.0, 1.0], tau_passive=[1.0])
    with pytest.raises(RobotModelError, match="shape"):
        stance_inverse_dynamics(dyn, data, home[:4], zero, [0.0, 1.0])
    with pytest.raises(RobotModelError, match="finite"):
        dyn.terms(data, [np.inf, 0, 0, 0, 0], zero)
    boom = JimiDynamics(scenario=Scenario(Mount.BOOM))
    with pytest.raises(RobotModelError, match="free mount"):
        seed_coordinates(boom, boom.create_data(), boom.home())
