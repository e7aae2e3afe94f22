"""URDF text of JIMI generated from the same description as the MJCF.

URDF has no planar joint either: the free mount is a chain world -> prismatic x -> prismatic z
-> revolute pitch -> body, through massless links, so pinocchio sees the same 5-dof chain in the
same order as MuJoCo. Every joint is ``revolute`` or ``prismatic`` (never ``continuous``, which
pinocchio would turn into a 2-coordinate cos/sin joint). The stand clamps the body with a fixed
joint. Frames ``foot`` and ``imu`` are massless links on fixed joints.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S
from backend.robot.description import JimiDescription, JointSpec, Link
from backend.robot.scenario import BASE_PITCH, BASE_X, BASE_Z, Mount, Scenario
from backend.robot.solids import Axis, Part, Shape, Vec3
from backend.robot.xml_text import num, sub, to_text, vec

#: Position limit written for the base coordinates, which have none (URDF needs a value).
BASE_LIMIT = 1000.0
#: rpy turning a link's z axis onto the named axis (URDF cylinders lie along z).
_RPY_Z_ONTO = {
    Axis.X: (0.0, math.pi / 2.0, 0.0),
    Axis.Y: (-math.pi / 2.0, 0.0, 0.0),
    Axis.Z: (0.0, 0.0, 0.0),
}


def _origin(parent: ET.Element, xyz: Vec3, rpy: Vec3 = (0.0, 0.0, 0.0)) -> None:
    sub(parent, "origin", xyz=vec(xyz), rpy=vec(rpy))


def _joint(
    root: ET.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: Vec3,
    axis: str | None = None,
) -> ET.Element:
    joint = sub(root, "joint", name=name, type=kind)
    sub(joint, "parent", link=parent)
    sub(joint, "child", link=child)
    _origin(joint, xyz)
    if axis is not None:
        sub(joint, "axis", xyz=axis)
    return joint


def _visual(link_el: ET.Element, part: Part) -> None:
    visual = sub(link_el, "visual", name=part.name)
    _origin(
        visual, part.center_m, _RPY_Z_ONTO[part.axis if part.shape is Shape.CYLINDER else Axis.Z]
    )
    geometry = sub(visual, "geometry")
    if part.shape is Shape.BOX:
        sub(geometry, "box", size=vec(part.dims_m))
    else:
        sub(geometry, "cylinder", radius=num(part.dims_m[0]), length=num(part.dims_m[1]))
    material = sub(visual, "material", name=f"{part.name}_material")
    sub(material, "color", rgba=vec(part.rgba))


def _link(root: ET.Element, link: Link) -> ET.Element:
    link_el = sub(root, "link", name=link.name)
    i = link.inertia
    inertial = sub(link_el, "inertial")
    _origin(inertial, i.com_m)
    sub(inertial, "mass", value=num(i.mass_kg))
    ixx, iyy, izz, ixy, ixz, iyz = (num(v) for v in i.inertia_kgm2)
    sub(inertial, "inertia", ixx=ixx, ixy=ixy, ixz=ixz, iyy=iyy, iyz=iyz, izz=izz)
    for part in link.parts:
        _visual(link_el, part)
    return link_el


def _hinge(root: ET.Element, joint: JointSpec, parent: str, child: str) -> None:
    el = _joint(root, joint.name, "revolute", parent, child, joint.origin_m, "0 1 0")
    lo, hi = joint.range_rad
    sub(
        el,
        "limit",
        lower=num(lo),
        upper=num(hi),
        effort=num(joint.torque_limit_nm),
        velocity=num(JOINT_SPEED_LIMIT_RAD_S),
    )
    # URDF has no armature: dynamics.py sets pinocchio's model.armature from the description.
    sub(el, "dynamics", damping=num(joint.damping_nms), friction="0.0")


def _base(root: ET.Element, desc: JimiDescription, scenario: Scenario) -> None:
    sub(root, "link", name="world")
    if scenario.mount is Mount.STAND:
        _joint(
            root, "stand_clamp", "fixed", "world", "body", (0.0, 0.0, scenario.clamp_height_m(desc))
        )
        return
    axes = {
        BASE_X: ("prismatic", "1 0 0"),
        BASE_Z: ("prismatic", "0 0 1"),
        BASE_PITCH: ("revolute", "0 1 0"),
    }
    names = scenario.base_joints
    links = ["world", *(f"{n}_link" for n in names[:-1]), "body"]
    for name, parent, child in zip(names, links[:-1], links[1:], strict=True):
        kind, axis = axes[name]
        el = _joint(root, name, kind, parent, child, (0.0, 0.0, 0.0), axis)
        sub(
            el,
            "limit",
            lower=num(-BASE_LIMIT),
            upper=num(BASE_LIMIT),
            effort="0.0",
            velocity=num(BASE_LIMIT),
        )
        if child != "body":
            sub(root, "link", name=child)


def robot_urdf(desc: JimiDescription, scenario: Scenario | None = None) -> str:
    """URDF of the robot on the given mount (default: free planar)."""
    scenario = Scenario() if scenario is None else scenario
    root = ET.Element("robot", name=scenario.model_name(desc))
    _base(root, desc, scenario)
    _link(root, desc.body)
    _hinge(root, desc.hip, "body", "thigh")
    _link(root, desc.thigh)
    _hinge(root, desc.knee, "thigh", "shank")
    shank = _link(root, desc.shank)
    collision = sub(shank, "collision", name="foot")
    _origin(collision, desc.foot_center_m)
    sub(sub(collision, "geometry"), "sphere", radius=num(desc.foot_radius_m))
    _joint(root, "foot_fixed", "fixed", "shank", "foot", desc.foot_center_m)
    sub(root, "link", name="foot")
    _joint(root, "imu_fixed", "fixed", "body", "imu", desc.imu_m)
    sub(root, "link", name="imu")
    return to_text(root)
