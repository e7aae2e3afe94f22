"""The elastic JIMI plant: the spring MuJoCo applies, its energy, holding, dropping, the scenes."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from backend.hyposea import (
    HypoSeaParams,
    ModelError,
    spring_deflection,
    spring_energy,
    spring_peak_deflection,
    spring_stiffness,
    spring_torque,
)
from backend.robot.description import jimi_description
from backend.robot.errors import RobotModelError
from backend.robot.mjcf import ROTOR_JOINTS, robot_mjcf
from backend.robot.scenario import Mount, Scenario
from sim.emulator import Emulator
from sim.errors import ScenarioError
from sim.headless import arm_boards
from sim.jimi_sea_plant import BOARD_NAMES, HIP, KNEE, LINK_JOINTS, JimiSeaPlant

P = HypoSeaParams()
N = P.gear_ratio


def _dofs(plant: JimiSeaPlant, index: int) -> tuple[int, int]:
    """(link dof, rotor dof) of actuator ``index``."""
    m = plant.model
    link = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, LINK_JOINTS[index])
    rotor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ROTOR_JOINTS[index])
    return int(m.jnt_dofadr[link]), int(m.jnt_dofadr[rotor])


@pytest.mark.parametrize("index", [KNEE, HIP])
def test_the_applied_spring_torque_is_the_hypocycloid_over_the_whole_stroke(index: int) -> None:
    plant = JimiSeaPlant(mount=Mount.STAND)
    link, rotor = _dofs(plant, index)
    worst = 0.0
    for q_e in np.linspace(-P.max_deflection_rad, P.max_deflection_rad, 61).tolist():
        plant.home(preload=False)
        plant.set_deflection(index, q_e)
        q_r = plant.sense(index).q_r_rad
        q_l = plant.sense(index).q_l_rad
        plant.step()  # bridge off: the spring alone acts
        expected = spring_torque(q_r / N - q_l, P.spring_k_n_per_m, P.spring_r_m, P.pretension_m)
        applied = plant.data.qfrc_applied
        assert applied[link] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert applied[rotor] == pytest.approx(-expected / N, rel=1e-12, abs=1e-12)
        worst = max(worst, abs(applied[link] - expected))
    assert worst < 1e-12


def test_the_stored_energy_at_the_stroke_end_is_the_integral_of_the_torque() -> None:
    plant = JimiSeaPlant(mount=Mount.STAND)
    plant.home(preload=False)
    end = math.pi / 2
    plant.set_deflection(KNEE, end)
    drive = plant.actuator(KNEE)
    grid = np.linspace(0.0, end, 4001)
    # The torque the plant applies (what the test above checks against MuJoCo) on a fine grid.
    torque = np.array([drive.spring_torque_nm(N * q, 0.0, 0.0, 0.0) for q in grid.tolist()])
    integral = float(np.sum((torque[1:] + torque[:-1]) * np.diff(grid)) / 2.0)
    stored = plant.energy().spring_j - spring_energy(
        plant.deflections()[HIP], P.spring_k_n_per_m, P.spring_r_m, P.pretension_m
    )
    assert stored == pytest.approx(integral, rel=1e-6)
    assert stored == pytest.approx(spring_energy(end, P.spring_k_n_per_m, 0.024, 0.010))


@pytest.mark.parametrize("p", [0.0, 0.010, 0.020])
def test_the_spring_inverse_holds_up_to_the_peak(p: float) -> None:
    k, r = P.spring_k_n_per_m, P.spring_r_m
    peak = spring_peak_deflection(r, p)
    assert math.radians(115) < peak <= math.radians(120) + 1e-12
    assert spring_stiffness(peak, k, r, p) == pytest.approx(0.0, abs=1e-9)
    for q_e in np.linspace(-0.999 * peak, 0.999 * peak, 41).tolist():
        tau = spring_torque(q_e, k, r, p)
        assert spring_deflection(tau, k, r, p) == pytest.approx(q_e, abs=1e-9)
    with pytest.raises(ModelError, match="peak"):
        spring_deflection(1.01 * spring_torque(peak, k, r, p), k, r, p)


def test_the_springs_start_preloaded_to_hold_the_home_pose() -> None:
    for mount in Mount:
        plant = JimiSeaPlant(mount=mount)
        for k, tau in enumerate(plant.holding_torques()):
            assert plant.deflections()[k] == pytest.approx(
                spring_deflection(tau, P.spring_k_n_per_m, P.spring_r_m, P.pretension_m)
            )
    free = JimiSeaPlant(mount=Mount.FREE)
    com = free.data.subtree_com[1]
    foot = free.data.site_xpos[mujoco.mj_name2id(free.model, mujoco.mjtObj.mjOBJ_SITE, "foot")]
    assert com[0] == pytest.approx(foot[0], abs=1e-12)  # balanced over the foot


def test_a_lower_clamp_bends_the_knee_until_the_foot_touches_the_plate() -> None:
    plant = JimiSeaPlant(mount=Mount.STAND, stand_hip_height_m=0.50)
    knee, _hip = plant.joint_angles()
    assert knee > 1.6  # more bent than the 1.4 rad home
    m, d = plant.model, plant.data
    foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot")
    assert d.geom_xpos[foot][2] - m.geom_size[foot][0] == pytest.approx(0.02, abs=1e-9)


def test_the_stand_holds_its_posture_under_the_position_pid() -> None:
    emulator = Emulator("stand")
    plant = emulator.plant
    assert isinstance(plant, JimiSeaPlant)
    home = plant.joint_angles()
    arm_boards(emulator, "hold")
    worst = 0.0
    for _ in range(40):  # 2 s in 50 ms chunks
        emulator.run_for(0.05)
        knee, hip = plant.joint_angles()
        worst = max(worst, abs(knee - home[0]), abs(hip - home[1]))
        for name in emulator.names:
            emulator.outbox(name)
    assert all(fw.armed and fw.bridge_on and not fw.faults for fw in emulator.firmwares)
    assert worst < 0.005
    assert plant.warnings() == {}


@pytest.mark.parametrize("mount", [Mount.FREE, Mount.BOOM])
def test_a_passive_drop_lands_and_comes_to_rest(mount: Mount) -> None:
    plant = JimiSeaPlant(mount=mount)
    plant.home(lift_m=0.10)
    assert plant.foot_normal_force() == 0.0
    start = plant.energy().total_j
    highest = start
    landed = False
    for n in range(8000):  # 4 s, bridges open
        plant.step()
        landed = landed or plant.foot_normal_force() > 0.0
        if n % 20 == 0:
            highest = max(highest, plant.energy().total_j)
    qvel = plant.data.qvel
    assert landed
    assert np.isfinite(plant.data.qpos).all() and np.isfinite(qvel).all()
    assert highest <= start + 1e-6  # nothing pumps energy in
    link_dofs = [_dofs(plant, k)[0] for k in (KNEE, HIP)]
    assert np.abs(qvel[: link_dofs[1] + 1]).max() < 0.01  # base and links at rest
    assert np.abs(qvel).max() < 0.5  # the free rotors ring down too
    assert plant.energy().total_j < start - 5.0  # the landing dissipated the fall
    assert plant.warnings() == {}


@pytest.mark.parametrize("mount", list(Mount))
def test_each_scene_steps_under_random_voltages_without_warnings(mount: Mount) -> None:
    plant = JimiSeaPlant(mount=mount)
    rng = np.random.default_rng(int(list(Mount).index(mount)))
    for n in range(2000):
        if n % 50 == 0:
            volts = rng.uniform(-P.supply_v, P.supply_v, 2).tolist()
        for k in range(2):
            plant.drive(k, volts[k])
        plant.step()
    assert np.isfinite(plant.data.qpos).all()
    assert plant.warnings() == {}


def test_the_elastic_mjcf_keeps_the_rigid_coordinates_first() -> None:
    desc = jimi_description(reflect_rotor=False)
    xml = robot_mjcf(desc, Scenario(Mount.BOOM), rotors=P, timestep_s=0.0005)
    model = mujoco.MjModel.from_xml_string(xml)
    names = [model.joint(j).name for j in range(model.njnt)]
    assert names == ["base_x", "base_z", "hip", "knee", "knee_rotor", "hip_rotor"]
    assert model.nu == 0 and model.opt.timestep == 0.0005
    assert model.dof_armature[-2:].tolist() == [P.j_rotor_kgm2] * 2
    key = model.key_qpos[0]
    assert key[4] == pytest.approx(N * key[3]) and key[5] == pytest.approx(N * key[2])
    with pytest.raises(RobotModelError, match="reflect_rotor"):
        robot_mjcf(jimi_description(), rotors=P)


def test_the_robot_scenarios_have_a_knee_and_a_hip_board() -> None:
    for scenario in ("jimi", "boom", "stand"):
        emulator = Emulator(scenario)
        assert emulator.names == BOARD_NAMES == ("Knee", "Hip")
        assert emulator.plant.actuator_count == 2
    with pytest.raises(ScenarioError, match="one robot"):
        Emulator("jimi", count=2)
    with pytest.raises(ScenarioError, match="physics_hz"):
        JimiSeaPlant(physics_hz=100.0)
