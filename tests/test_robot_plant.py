"""The MuJoCo plant: state conventions, contact force, energy, and a passive drop."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from backend.robot import benchmark
from backend.robot.description import jimi_description
from backend.robot.dynamics import JimiDynamics
from backend.robot.errors import RobotModelError
from backend.robot.inverse_dynamics import stance_inverse_dynamics
from backend.robot.mjcf import robot_mjcf
from backend.robot.scenario import Mount, Scenario
from sim.jimi_plant import EXPORTED_MOUNTS, JimiPlant, StateMap, load_exported


@pytest.mark.parametrize("mount", list(Mount), ids=lambda m: m.value)
def test_state_maps_round_trip_and_sites_agree_with_pinocchio(mount: Mount) -> None:
    scenario = Scenario(mount)
    plant = JimiPlant.generated(scenario=scenario)
    dyn = JimiDynamics(scenario=scenario)
    data = dyn.create_data()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, v = rng.uniform(-2.0, 2.0, dyn.nv), rng.uniform(-2.0, 2.0, dyn.nv)
        plant.set_state(q, v)
        q2, v2 = plant.state()
        np.testing.assert_array_equal(q2, q)
        np.testing.assert_array_equal(v2, v)
        world_M_foot = dyn.world_M_foot(data, q)
        np.testing.assert_allclose(world_M_foot[:3, 3], plant.data.site("foot").xpos, atol=1e-15)
        np.testing.assert_allclose(
            world_M_foot[:3, :3], plant.data.site("foot").xmat.reshape(3, 3), atol=1e-15
        )
    assert plant.state_map.names == scenario.coordinate_names


def test_state_map_refuses_a_flipped_axis() -> None:
    xml = robot_mjcf(jimi_description()).replace(
        'type="hinge" axis="0 1 0"', 'type="hinge" axis="0 -1 0"'
    )
    model = mujoco.MjModel.from_xml_string(xml)
    with pytest.raises(RobotModelError, match="to match pinocchio"):
        StateMap.build(model, Scenario())
    stand = mujoco.MjModel.from_xml_string(robot_mjcf(jimi_description(), Scenario(Mount.STAND)))
    with pytest.raises(RobotModelError, match="no joint 'base_x'"):
        StateMap.build(stand, Scenario())
    with pytest.raises(RobotModelError, match="expected only"):
        StateMap.build(
            mujoco.MjModel.from_xml_string(robot_mjcf(jimi_description())), Scenario(Mount.STAND)
        )


def test_kinetic_energy_counts_armature_like_pinocchio() -> None:
    plant = JimiPlant.generated()
    dyn = JimiDynamics()
    data = dyn.create_data()
    rng = np.random.default_rng(6)
    for _ in range(20):
        q, v = rng.uniform(-2.0, 2.0, 5), rng.uniform(-3.0, 3.0, 5)
        plant.set_state(q, v)
        energy = plant.energy()
        terms = dyn.terms(data, q, v)
        assert energy.kinetic_j == pytest.approx(0.5 * v @ terms.mass_matrix @ v, rel=1e-12)
        assert energy.potential_j == pytest.approx(8.3 * 9.81 * terms.world_p_com[2], rel=1e-12)


def test_dropped_from_10_cm_with_passive_joints_it_lands_and_comes_to_rest() -> None:
    plant = JimiPlant.generated()
    q, v = plant.state()
    plant.set_state(q + np.array([0.0, 0.10, 0.0, 0.0, 0.0]), v)
    start = plant.energy().total_j
    highest = start
    touched = False
    for _ in range(5000):  # 5 s
        plant.step()
        highest = max(highest, plant.energy().total_j)
        touched = touched or plant.foot_contact_force_world()[2] > 0.0
    q, v = plant.state()
    assert np.isfinite(q).all() and np.isfinite(v).all()
    assert touched
    assert highest < start + 0.01 * abs(start)  # soft contacts may add a little, never much
    assert plant.energy().kinetic_j < 1e-3
    assert plant.energy().total_j < start
    assert plant.warnings() == {}


def test_stand_torques_from_stance_inverse_dynamics_press_the_plate_as_asked() -> None:
    """On the stand, the foot on the force plate: contact force, plate sensor and GRF agree."""
    scenario = Scenario(Mount.STAND)
    plant = JimiPlant.generated(scenario=scenario)
    dyn = JimiDynamics(scenario=scenario)
    data = dyn.create_data()
    grf = np.array([15.0, 120.0])
    sol = stance_inverse_dynamics(dyn, data, dyn.home(), np.zeros(2), grf)
    plant.set_joint_torques(sol.tau_nm)
    plant.step(2000)
    force = plant.foot_contact_force_world()
    np.testing.assert_allclose(force, plant.data.sensor("plate_force").data, atol=1e-9)
    # The force acts at the contact point: through that point's Jacobian it must be exactly
    # the generalized force of MuJoCo's constraints (sign and frame of the extraction).
    (contact,) = plant.data.contact[: plant.data.ncon]
    jac = np.zeros((3, plant.model.nv))
    mujoco.mj_jac(plant.model, plant.data, jac, None, contact.pos, plant.model.body("shank").id)
    np.testing.assert_allclose(jac.T @ force, plant.data.qfrc_constraint, atol=1e-9)
    # The seed's point foot versus a 2 cm sphere that sinks about a millimetre: the friction
    # force's moment about the foot centre (r F_x ~ 0.3 Nm) and the sinking shift the GRF
    # by a few per cent.
    np.testing.assert_allclose(force[[0, 2]], grf, rtol=0.05)
    assert np.abs(plant.state()[1]).max() < 5e-3  # settled (soft friction creeps slowly)


def test_torque_inputs_are_validated_and_clamped_by_the_motors() -> None:
    plant = JimiPlant.generated()
    with pytest.raises(RobotModelError, match="tau_nm"):
        plant.set_joint_torques([1.0, 2.0, 3.0])
    with pytest.raises(RobotModelError, match="tau_nm"):
        plant.set_joint_torques([np.nan, 0.0])
    plant.set_joint_torques([500.0, -500.0])
    plant.step()
    np.testing.assert_allclose(plant.data.actuator_force, [65.0, -65.0])
    with pytest.raises(RobotModelError, match="keyframe"):
        plant.reset("crouch")


def test_exported_plants_load_by_name() -> None:
    for name in EXPORTED_MOUNTS:
        assert load_exported(name).scenario.mount is EXPORTED_MOUNTS[name]
    with pytest.raises(RobotModelError, match="unknown model"):
        load_exported("biped")


def test_benchmark_runs() -> None:
    cost = benchmark.measure(number=200, repeat=1)
    assert cost.terms_us > 0.0 and cost.bare_pinocchio_us > 0.0
