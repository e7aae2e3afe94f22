"""JIMI's description: masses, inertias, poses and the refusal of bad values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from backend.hyposea import HypoSeaParams
from backend.robot.description import (
    AUTONOMOUS_MASS_KG,
    BODY_LENGTH_M,
    HIP_ABOVE_BODY_END_M,
    HYPOSEA_V2_MASS_KG,
    MINIMAL_MASS_KG,
    JointSpec,
    Variant,
    jimi_description,
    standing_pose,
)
from backend.robot.errors import RobotModelError
from backend.robot.scenario import Mount, Scenario
from backend.robot.solids import Axis, Part, RigidInertia, Shape, combine_inertias
from drivers.errors import JimiError


def _part_masses(variant: Variant) -> dict[str, float]:
    desc = jimi_description(variant)
    return {p.name: p.mass_kg for link in desc.links for p in link.parts}


def test_minimal_robot_weighs_8_3_kg_with_the_remainder_on_the_body() -> None:
    desc = jimi_description()
    assert desc.total_mass_kg == pytest.approx(MINIMAL_MASS_KG, abs=1e-12)
    masses = _part_masses(Variant.MINIMAL)
    listed = 0.976 + 0.518 + 0.171 + 2 * HYPOSEA_V2_MASS_KG
    assert listed == pytest.approx(7.431, abs=1e-12)
    assert masses["electronics"] == pytest.approx(8.3 - 7.431, abs=1e-12)
    assert "electronics" in {p.name for p in desc.body.parts}
    assert masses["hip_actuator"] == masses["knee_actuator"] == HYPOSEA_V2_MASS_KG


def test_autonomous_robot_weighs_10_9_kg_with_battery_on_the_body() -> None:
    desc = jimi_description(Variant.AUTONOMOUS)
    assert desc.total_mass_kg == pytest.approx(AUTONOMOUS_MASS_KG, abs=1e-12)
    assert desc.name == "jimi_autonomous"
    battery = next(p for p in desc.body.parts if p.name == "battery_computer")
    assert battery.mass_kg == pytest.approx(2.6, abs=1e-12)
    # The leg is the same robot's.
    assert desc.thigh == jimi_description().thigh
    assert desc.shank == jimi_description().shank


def test_box_and_cylinder_inertias_follow_the_textbook() -> None:
    box = Part("b", 2.0, Shape.BOX, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0)).inertia
    assert box.inertia_kgm2[:3] == pytest.approx(
        (2.0 * (0.04 + 0.09) / 12.0, 2.0 * (0.01 + 0.09) / 12.0, 2.0 * (0.01 + 0.04) / 12.0),
        rel=1e-15,
    )
    cyl = Part("c", 3.0, Shape.CYLINDER, (0.05, 0.4), (0.0, 0.0, 0.0), Axis.Y).inertia
    across = 3.0 * (3.0 * 0.05**2 + 0.4**2) / 12.0
    assert cyl.inertia_kgm2[:3] == pytest.approx((across, 3.0 * 0.05**2 / 2.0, across), rel=1e-15)


def test_combined_inertia_uses_the_parallel_axis_theorem() -> None:
    tiny = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    a = RigidInertia(1.0, (0.0, 0.0, 1.0), tiny)
    b = RigidInertia(3.0, (0.0, 0.0, -1.0 / 3.0), tiny)
    both = combine_inertias((a, b))
    assert both.mass_kg == 4.0
    assert both.com_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-16)
    # Point masses on the z axis: 1 * 1^2 + 3 * (1/3)^2 about x and y, nothing about z.
    assert both.inertia_kgm2 == pytest.approx((4.0 / 3.0, 4.0 / 3.0, 0.0, 0.0, 0.0, 0.0))
    offset = combine_inertias((RigidInertia(2.0, (0.1, 0.2, 0.0), tiny),)).inertia_kgm2
    assert offset == pytest.approx((0.0,) * 6, abs=1e-17)


size = st.floats(0.01, 1.0)


@given(st.floats(0.1, 10.0), size, size, size, st.floats(-0.5, 0.5))
def test_two_halves_of_a_box_lump_into_the_whole_box(
    mass: float, a: float, b: float, c: float, z0: float
) -> None:
    whole = Part("whole", mass, Shape.BOX, (a, b, c), (0.1, -0.2, z0)).inertia
    halves = tuple(
        Part(f"h{k}", mass / 2.0, Shape.BOX, (a, b, c / 2.0), (0.1, -0.2, z0 + s * c / 4.0)).inertia
        for k, s in enumerate((-1.0, 1.0))
    )
    lumped = combine_inertias(halves)
    assert lumped.mass_kg == pytest.approx(whole.mass_kg, rel=1e-15)
    assert lumped.com_m == pytest.approx(whole.com_m, rel=1e-12, abs=1e-15)
    np.testing.assert_allclose(lumped.matrix(), whole.matrix(), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("variant", list(Variant))
def test_every_link_inertia_is_physical(variant: Variant) -> None:
    for link in jimi_description(variant).links:
        inertia = link.inertia
        eig = np.linalg.eigvalsh(inertia.matrix())
        assert (eig > 0).all(), link.name
        # Triangle inequality of principal moments (MuJoCo refuses inertias that break it).
        assert eig[0] + eig[1] >= eig[2], link.name
        assert inertia.mass_kg == pytest.approx(sum(p.mass_kg for p in link.parts), abs=1e-15)


def test_armature_and_damping_are_the_rotor_reflected_through_the_gear() -> None:
    sea = HypoSeaParams()
    desc = jimi_description(sea=sea)
    for joint in (desc.hip, desc.knee):
        assert joint.armature_kgm2 == sea.j_rotor_kgm2 * 17.0**2
        assert joint.damping_nms == sea.b_rotor_nms * 17.0**2
    bare = jimi_description(reflect_rotor=False)
    assert bare.hip.armature_kgm2 == bare.knee.armature_kgm2 == 0.0
    assert bare.hip.damping_nms == 0.0


def test_standing_pose_puts_the_foot_under_the_hip_and_the_top_near_95_cm() -> None:
    desc = jimi_description()
    pose = standing_pose(desc)
    l1, l2 = desc.thigh_length_m, desc.shank_length_m
    h, k = pose.hip_rad, pose.knee_rad
    assert -l1 * math.sin(h) - l2 * math.sin(h + k) == pytest.approx(0.0, abs=1e-15)
    top = pose.hip_height_m + BODY_LENGTH_M - HIP_ABOVE_BODY_END_M
    assert 0.90 < top < 1.00
    assert h < 0.0 < k  # thigh forward, knee bent forward


def test_home_q_of_each_mount() -> None:
    desc = jimi_description()
    pose = standing_pose(desc)
    assert Scenario().home_q(desc) == (0.0, pose.hip_height_m, 0.0, pose.hip_rad, pose.knee_rad)
    assert Scenario(Mount.BOOM).home_q(desc) == (
        0.0,
        pose.hip_height_m,
        pose.hip_rad,
        pose.knee_rad,
    )
    assert Scenario(Mount.STAND).home_q(desc) == (pose.hip_rad, pose.knee_rad)
    assert Scenario(Mount.STAND, 0.7).clamp_height_m(desc) == 0.7


def test_bad_values_are_refused_with_the_robot_error() -> None:
    assert issubclass(RobotModelError, JimiError)
    with pytest.raises(RobotModelError, match="mass_kg"):
        Part("p", -1.0, Shape.BOX, (0.1, 0.1, 0.1), (0.0, 0.0, 0.0))
    with pytest.raises(RobotModelError, match="needs 2 dimensions"):
        Part("p", 1.0, Shape.CYLINDER, (0.1, 0.1, 0.1), (0.0, 0.0, 0.0))
    with pytest.raises(RobotModelError, match="dimension"):
        Part("p", 1.0, Shape.BOX, (0.1, float("nan"), 0.1), (0.0, 0.0, 0.0))
    with pytest.raises(RobotModelError, match="lower < upper"):
        JointSpec("j", (0.0, 0.0, 0.0), (1.0, 0.0), 0.0, 0.0, 1.0)
    with pytest.raises(RobotModelError, match=r"Mount\.STAND"):
        Scenario(Mount.FREE, stand_hip_height_m=0.5)
    with pytest.raises(RobotModelError, match="stand_hip_height_m"):
        Scenario(Mount.STAND, stand_hip_height_m=-0.5)
    with pytest.raises(RobotModelError, match="knee range"):
        standing_pose(jimi_description(), knee_rad=3.0)
