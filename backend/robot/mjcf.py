"""MJCF text of JIMI generated from the description (pure strings: backend never imports MuJoCo).

Files follow mujoco_menagerie: ``<name>.xml`` holds the robot (defaults, bodies, actuators,
sensors, ``home`` keyframe) and ``<name>_scene.xml`` includes it and adds floor, light and sky.
MuJoCo has no planar joint, so the free mount is slide x, slide z, hinge pitch, all in the body.
The slides' ``ref`` equals the body's rest position, so qpos holds the hip axis' world
coordinates, exactly like pinocchio's q.

The elastic variant (``rotors=...``, for the firmware-driven emulator) gives each HypoSEA rotor
its own hinge in motor-shaft coordinates: ``hip_rotor`` on the body, ``knee_rotor`` on the
thigh, where the actuator housings are. Spring and motor torques are then applied by the
emulator, so that variant has no ``motor`` actuators; its qpos is the rigid model's followed by
``knee_rotor, hip_rotor``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from backend.hyposea import HypoSeaParams
from backend.robot.description import JimiDescription, JointSpec, Link
from backend.robot.errors import RobotModelError
from backend.robot.scenario import (
    BASE_PITCH,
    BASE_X,
    BASE_Z,
    FORCE_PLATE_TOP_M,
    Mount,
    Scenario,
)
from backend.robot.solids import Axis, Shape, Vec3
from backend.robot.xml_text import num, sub, to_text, vec

#: Simulation step (1 kHz): resolves the rigid joints and the foot impacts.
TIMESTEP_S = 0.001
#: The foot geom's own solref time constant [s], see ``_defaults``.
FOOT_SOLREF_TIMECONST_S = 0.005
#: MuJoCo's default solref time constant, which the world's geoms (plate, floor) keep [s].
WORLD_SOLREF_TIMECONST_S = 0.02
#: Time constant of the foot's contact with the plate or the floor (critically damped) [s]:
#: MuJoCo mixes the two geoms' solref weighted by their solmix (1 each), so the contact gets
#: the mean of the foot's and the world's, not the foot's own.
FOOT_CONTACT_TIMECONST_S = 0.5 * (FOOT_SOLREF_TIMECONST_S + WORLD_SOLREF_TIMECONST_S)
#: Force plate half extents (x, y, z).
FORCE_PLATE_HALF_M = (0.15, 0.08, FORCE_PLATE_TOP_M / 2.0)
_ZAXIS = {Axis.X: "1 0 0", Axis.Y: "0 1 0"}
#: Rotor hinge names of the elastic variant, in qpos order (after the rigid coordinates).
ROTOR_JOINTS = ("knee_rotor", "hip_rotor")


def _defaults(root: ET.Element, desc: JimiDescription) -> None:
    default = sub(root, "default")
    jimi = sub(default, "default", class_="jimi")
    sub(jimi, "joint", type="hinge", axis="0 1 0")
    # Robot geoms touch world geoms (conaffinity 1) but never each other: the leg swings
    # beside the body, and the planar model has no lateral clearance to resolve.
    sub(jimi, "geom", contype="1", conaffinity="0", condim="3", group="2")
    sub(jimi, "site", group="4", size="0.01", rgba="1 0.5 0 1")
    sub(jimi, "motor", ctrllimited="true")
    base = sub(jimi, "default", class_="base")
    sub(base, "joint", armature="0", damping="0", limited="false")
    foot = sub(jimi, "default", class_="foot")
    # The foot's 5 ms is averaged with the world geom's 20 ms: its contacts are 12.5 ms
    # (FOOT_CONTACT_TIMECONST_S), 0.63 mm of sink at 40 N and 1.4 mm at 120 N on the plate.
    # Kept so on purpose: a contact of 5 ms itself (0.17 and 0.41 mm) lets a foot sliding at
    # mu 1 leave the plate twice as often (25 single steps in the 1 s scrape, against 12),
    # since its damping's lift grows as the time constant shrinks (docs/control.md), and the
    # hopping figures were all measured on 12.5 ms.
    sub(
        foot,
        "geom",
        friction=f"{num(desc.foot_friction)} 0.005 0.0001",
        solref=f"{num(FOOT_SOLREF_TIMECONST_S)} 1",
        rgba="0.1 0.1 0.1 1",
    )


def _link_contents(parent: ET.Element, link: Link) -> None:
    i = link.inertia
    sub(parent, "inertial", pos=vec(i.com_m), mass=num(i.mass_kg), fullinertia=vec(i.inertia_kgm2))
    for part in link.parts:
        attrs = {"name": part.name, "pos": vec(part.center_m), "rgba": vec(part.rgba)}
        if part.shape is Shape.BOX:
            attrs |= {"type": "box", "size": vec(d / 2.0 for d in part.dims_m)}
        else:
            radius, length = part.dims_m
            attrs |= {"type": "cylinder", "size": vec((radius, length / 2.0))}
            if part.axis is not Axis.Z:
                attrs["zaxis"] = _ZAXIS[part.axis]
        sub(parent, "geom", **attrs)


def _hinge(parent: ET.Element, joint: JointSpec) -> None:
    sub(
        parent,
        "joint",
        name=joint.name,
        range=vec(joint.range_rad),
        armature=num(joint.armature_kgm2),
        damping=num(joint.damping_nms),
    )


def _part_center(link: Link, name: str) -> Vec3:
    for part in link.parts:
        if part.name == name:
            return part.center_m
    raise RobotModelError(f"link {link.name!r} has no part {name!r} to put a rotor in")


def _rotor(parent: ET.Element, name: str, pos: Vec3, sea: HypoSeaParams) -> None:
    # Motor-shaft coordinates, as on the bench: armature = J_r, damping = b_r. The body is
    # massless (its housing's mass is already in the link) and has no geom: it touches nothing.
    body = sub(parent, "body", name=name, pos=vec(pos))
    sub(
        body,
        "joint",
        name=name,
        armature=num(sea.j_rotor_kgm2),
        damping=num(sea.b_rotor_nms),
        limited="false",
    )
    sub(body, "inertial", pos="0 0 0", mass="1e-06", diaginertia="1e-10 1e-10 1e-10")


def _robot_body(
    world: ET.Element, desc: JimiDescription, scenario: Scenario, rotors: HypoSeaParams | None
) -> None:
    # Rest pose (qpos0): on the stand the clamp height, otherwise straight leg, sole on z = 0.
    straight_leg_m = desc.thigh_length_m + desc.shank_length_m + desc.foot_radius_m
    z0 = scenario.clamp_height_m(desc) if scenario.mount is Mount.STAND else straight_leg_m
    body = sub(world, "body", name="body", pos=vec((0.0, 0.0, z0)), childclass="jimi")
    joints = scenario.base_joints
    if BASE_X in joints:
        sub(body, "joint", name=BASE_X, class_="base", type="slide", axis="1 0 0")
    if BASE_Z in joints:
        # ref = rest height: qpos is then the absolute hip height, as in pinocchio.
        sub(body, "joint", name=BASE_Z, class_="base", type="slide", axis="0 0 1", ref=num(z0))
    if BASE_PITCH in joints:
        sub(body, "joint", name=BASE_PITCH, class_="base")
    _link_contents(body, desc.body)
    sub(body, "site", name="imu", pos=vec(desc.imu_m))
    sub(body, "site", name="hip", pos=vec(desc.hip.origin_m))
    thigh = sub(body, "body", name="thigh", pos=vec(desc.hip.origin_m))
    _hinge(thigh, desc.hip)
    _link_contents(thigh, desc.thigh)
    shank = sub(thigh, "body", name="shank", pos=vec(desc.knee.origin_m))
    _hinge(shank, desc.knee)
    _link_contents(shank, desc.shank)
    sub(shank, "site", name="knee", pos="0 0 0")
    foot = desc.foot_center_m
    sub(
        shank,
        "geom",
        name="foot",
        class_="foot",
        type="sphere",
        size=num(desc.foot_radius_m),
        pos=vec(foot),
    )
    # The touch sensor counts contacts inside the site volume: slightly larger than the foot.
    sub(
        shank, "site", name="foot", type="sphere", size=num(desc.foot_radius_m * 1.1), pos=vec(foot)
    )
    if rotors is not None:
        # Appended after the leg, so that qpos keeps the rigid order and ends with the rotors.
        _rotor(thigh, ROTOR_JOINTS[0], _part_center(desc.thigh, "knee_actuator"), rotors)
        _rotor(body, ROTOR_JOINTS[1], _part_center(desc.body, "hip_actuator"), rotors)


def _actuators_and_sensors(
    root: ET.Element, desc: JimiDescription, scenario: Scenario, motors: bool
) -> None:
    actuator = sub(root, "actuator")
    for joint in (desc.hip, desc.knee) if motors else ():
        lim = joint.torque_limit_nm
        sub(
            actuator,
            "motor",
            name=joint.name,
            joint=joint.name,
            class_="jimi",
            ctrlrange=vec((-lim, lim)),
        )
    sensor = sub(root, "sensor")
    for joint in (desc.hip, desc.knee):
        sub(sensor, "jointpos", name=f"{joint.name}_pos", joint=joint.name)
        sub(sensor, "jointvel", name=f"{joint.name}_vel", joint=joint.name)
        if motors:
            sub(sensor, "actuatorfrc", name=f"{joint.name}_torque", actuator=joint.name)
    sub(sensor, "gyro", name="imu_gyro", site="imu")
    sub(sensor, "accelerometer", name="imu_acc", site="imu")
    sub(sensor, "framequat", name="imu_quat", objtype="site", objname="imu")
    sub(sensor, "framepos", name="foot_pos", objtype="site", objname="foot")
    sub(sensor, "touch", name="foot_touch", site="foot")
    if scenario.mount is Mount.STAND:
        sub(sensor, "force", name="plate_force", site="force_plate")
        sub(sensor, "torque", name="plate_torque", site="force_plate")


def _force_plate(world: ET.Element, desc: JimiDescription, scenario: Scenario) -> None:
    clamp_z = scenario.clamp_height_m(desc)
    # The stand: a visual post behind the body carrying the clamp.
    sub(
        world,
        "geom",
        name="stand_post",
        type="box",
        contype="0",
        conaffinity="0",
        group="1",
        size=vec((0.02, 0.02, clamp_z / 2.0)),
        pos=vec((-0.12, 0.0, clamp_z / 2.0)),
        rgba="0.5 0.5 0.5 1",
    )
    half = FORCE_PLATE_HALF_M
    plate = sub(world, "body", name="force_plate", pos=vec((0.0, desc.leg_lateral_m, half[2])))
    # No inertial: a static body needs none, so the force sensor reads the foot's push alone.
    sub(plate, "geom", name="force_plate", type="box", size=vec(half), rgba="0.8 0.6 0.2 1")
    sub(plate, "site", name="force_plate", pos=vec((0.0, 0.0, half[2])), group="4", size="0.01")


def robot_mjcf(
    desc: JimiDescription,
    scenario: Scenario | None = None,
    *,
    rotors: HypoSeaParams | None = None,
    timestep_s: float = TIMESTEP_S,
) -> str:
    """The robot file (``jimi.xml``, ``boom.xml``, ``stand.xml``): no floor, no light.

    The stand's file also holds the stand itself and the force plate with its sensors.
    ``rotors`` builds the elastic variant (rotor hinges with these rotor constants, no motors);
    its description must come from ``jimi_description(reflect_rotor=False)``, or the rotors
    would be counted twice. The ``home`` keyframe then has every spring at zero deflection.
    """
    scenario = Scenario() if scenario is None else scenario
    if rotors is not None and (desc.hip.armature_kgm2 or desc.knee.armature_kgm2):
        raise RobotModelError(
            "rotors need a description with reflect_rotor=False (armature already holds them)"
        )
    if not 1e-5 <= timestep_s <= 0.01:
        raise RobotModelError(f"timestep_s must lie in [1e-5, 0.01] s, got {timestep_s!r}")
    root = ET.Element("mujoco", model=scenario.model_name(desc))
    sub(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="false")
    # Elliptic friction cones with impratio 10: MuJoCo's soft friction otherwise lets a
    # loaded foot creep centimetres per second on the force plate.
    sub(
        root,
        "option",
        timestep=num(timestep_s),
        integrator="implicitfast",
        cone="elliptic",
        impratio="10",
    )
    _defaults(root, desc)
    world = sub(root, "worldbody")
    _robot_body(world, desc, scenario, rotors)
    if scenario.mount is Mount.STAND:
        _force_plate(world, desc, scenario)
    _actuators_and_sensors(root, desc, scenario, motors=rotors is None)
    keyframe = sub(root, "keyframe")
    home = scenario.home_q(desc)
    if rotors is None:
        sub(keyframe, "key", name="home", qpos=vec(home), ctrl="0 0")
    else:
        # Rotor angles N q: springs at zero deflection (the plant preloads them to hold the pose).
        hip, knee = home[-2:]
        n = rotors.gear_ratio
        sub(keyframe, "key", name="home", qpos=vec((*home, n * knee, n * hip)))
    return to_text(root)


def scene_mjcf(robot_file: str, model_name: str) -> str:
    """A scene that includes ``robot_file`` and owns floor, light, sky and the camera view."""
    root = ET.Element("mujoco", model=f"{model_name} scene")
    sub(root, "include", file=robot_file)
    sub(root, "statistic", center="0 0 0.5", extent="1.2")
    visual = sub(root, "visual")
    sub(visual, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3", specular="0 0 0")
    sub(visual, "rgba", haze="0.15 0.25 0.35 1")
    # Look along +y at the x-z plane the robot moves in.
    sub(visual, "global", azimuth="90", elevation="-15")
    asset = sub(root, "asset")
    sub(
        asset,
        "texture",
        type="skybox",
        builtin="gradient",
        rgb1="0.3 0.5 0.7",
        rgb2="0 0 0",
        width="512",
        height="3072",
    )
    sub(
        asset,
        "texture",
        type="2d",
        name="groundplane",
        builtin="checker",
        mark="edge",
        rgb1="0.2 0.3 0.4",
        rgb2="0.1 0.2 0.3",
        markrgb="0.8 0.8 0.8",
        width="300",
        height="300",
    )
    sub(
        asset,
        "material",
        name="groundplane",
        texture="groundplane",
        texuniform="true",
        texrepeat="5 5",
        reflectance="0.2",
    )
    world = sub(root, "worldbody")
    sub(world, "light", pos="0 0 1.5", dir="0 0 -1", type="directional")
    sub(world, "geom", name="floor", size="0 0 0.05", type="plane", material="groundplane")
    return to_text(root)
