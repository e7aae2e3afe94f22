"""JIMI's geometry and inertia, written once: the MJCF, the URDF and pinocchio come from here.

Frames (SI units, right-handed, every hinge turns about +y):

- ``world``: x forward, z up, y lateral; the robot moves in the x-z plane. A positive angle
  about +y tilts a link's upper end towards +x (clockwise when drawn with x right, z up).
- ``body``: origin on the hip axis, z along the body (up at zero pitch).
- ``thigh``: origin on the hip axis; the knee axis at (0, 0, -thigh_length): at q = 0 the leg
  hangs straight down.
- ``shank``: origin on the knee axis; the foot centre at (0, leg_lateral, -shank_length).

A positive knee angle swings the shank backwards (the knee points forward, as a human's), and
a positive hip angle swings the thigh backwards. Where every number comes from, and why each
mass sits where it does, is written in ``sim/models/README.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from backend.hyposea import JOINT_TORQUE_LIMIT_NM, HypoSeaParams
from backend.robot.errors import RobotModelError
from backend.robot.solids import (
    ACTUATOR_RGBA,
    BATTERY_RGBA,
    ELECTRONICS_RGBA,
    Axis,
    Part,
    RigidInertia,
    Shape,
    Vec3,
    check_positive,
    combine_inertias,
)

#: Total mass of the minimal robot (seed 000: "8.3 kg (minimally)").
MINIMAL_MASS_KG = 8.3
#: Total mass of the autonomous robot (seed 000: "10.9 kg (autonomous)").
AUTONOMOUS_MASS_KG = 10.9
#: Mass of one HypoSEA-v2 (seed 000, performance table).
HYPOSEA_V2_MASS_KG = 2.883
#: CFRP structure masses (seed 000): body, thigh and shank.
BODY_CFRP_MASS_KG = 0.976
THIGH_CFRP_MASS_KG = 0.518
SHANK_CFRP_MASS_KG = 0.171
#: Link lengths (seed 000): body 51 cm, thigh 40 cm (hip to knee), shank 27 cm (knee to foot).
BODY_LENGTH_M = 0.51
THIGH_LENGTH_M = 0.40
SHANK_LENGTH_M = 0.27
#: The hip axis sits this far above the lower end of the body shell (a design choice).
HIP_ABOVE_BODY_END_M = 0.10
#: HypoSEA-v2 housing drawn as a solid cylinder: 12.4 cm diameter (seed 000), 9 cm deep.
HYPOSEA_RADIUS_M = 0.062
HYPOSEA_DEPTH_M = 0.09
#: The leg moves in the plane y = LEG_LATERAL_M, beside the body shell.
LEG_LATERAL_M = 0.09
#: Knee angle of the ``home`` keyframe; puts the top of the body about 95 cm up (seed 000).
HOME_KNEE_RAD = 1.4


class Variant(StrEnum):
    """Which JIMI: the minimal 8.3 kg robot or the 10.9 kg autonomous one."""

    MINIMAL = "minimal"
    AUTONOMOUS = "autonomous"


@dataclass(frozen=True, slots=True)
class Link:
    """A rigid link made of parts."""

    name: str
    """Frame name: ``body``, ``thigh`` or ``shank``."""
    parts: tuple[Part, ...]
    """Pieces rigidly attached to the link frame."""

    def __post_init__(self) -> None:
        if not self.parts:
            raise RobotModelError(f"link {self.name!r} has no parts")

    @property
    def inertia(self) -> RigidInertia:
        """All parts lumped into one rigid body."""
        return combine_inertias(tuple(p.inertia for p in self.parts))


@dataclass(frozen=True, slots=True)
class JointSpec:
    """An actuated hinge about +y of its parent frame."""

    name: str
    """``hip`` or ``knee``."""
    origin_m: Vec3
    """Child frame origin (the axis) in the parent frame."""
    range_rad: tuple[float, float]
    """Hard stops (lower, upper)."""
    armature_kgm2: float
    """Reflected rotor inertia J_r N^2 seen at the joint when the SEA is modelled rigidly."""
    damping_nms: float
    """Viscous friction at the joint (the rotor's b_r N^2 when modelled rigidly)."""
    torque_limit_nm: float
    """Largest commanded joint torque."""

    def __post_init__(self) -> None:
        lo, hi = self.range_rad
        if not lo < hi:
            raise RobotModelError(f"joint {self.name!r}: range needs lower < upper, got {lo, hi}")
        if self.armature_kgm2 < 0 or self.damping_nms < 0:
            raise RobotModelError(f"joint {self.name!r}: armature and damping must be >= 0")
        check_positive(f"joint {self.name!r} torque_limit_nm", self.torque_limit_nm)


@dataclass(frozen=True, slots=True)
class JimiDescription:
    """The whole robot: three links, two hinges, a spherical foot and an IMU site."""

    name: str
    """Model name (``jimi`` or ``jimi_autonomous``)."""
    body: Link
    """Body (base) link: shell, hip actuator, electronics (and battery)."""
    thigh: Link
    """Thigh link: CFRP beam and the knee actuator."""
    shank: Link
    """Shank link: CFRP tube with the foot at its end."""
    hip: JointSpec
    """Hinge body -> thigh."""
    knee: JointSpec
    """Hinge thigh -> shank."""
    foot_radius_m: float = 0.02
    """Radius of the rubber foot sphere centred at the shank's end."""
    foot_friction: float = 1.0
    """Sliding friction coefficient of the foot on the ground."""
    imu_m: Vec3 = (0.0, 0.0, 0.20)
    """IMU site in the body frame."""
    leg_lateral_m: float = LEG_LATERAL_M
    """y of the leg plane (thigh, shank, foot) in the link frames."""
    shank_length_m: float = SHANK_LENGTH_M
    """Knee axis to foot centre."""
    links: tuple[Link, ...] = field(init=False, repr=False)
    """(body, thigh, shank), from root to foot."""

    def __post_init__(self) -> None:
        check_positive("foot_radius_m", self.foot_radius_m)
        check_positive("foot_friction", self.foot_friction)
        check_positive("shank_length_m", self.shank_length_m)
        check_positive("thigh length (-knee.origin_m z)", self.thigh_length_m)
        object.__setattr__(self, "links", (self.body, self.thigh, self.shank))
        names = [p.name for link in self.links for p in link.parts]
        if len(set(names)) != len(names):
            raise RobotModelError(f"part names must be unique, got {names}")

    @property
    def thigh_length_m(self) -> float:
        """Hip axis to knee axis."""
        return -self.knee.origin_m[2]

    @property
    def foot_center_m(self) -> Vec3:
        """Foot sphere centre in the shank frame (the ``foot`` frame/site)."""
        return (0.0, self.leg_lateral_m, -self.shank_length_m)

    @property
    def total_mass_kg(self) -> float:
        """Sum of every part's mass."""
        return math.fsum(p.mass_kg for link in self.links for p in link.parts)


def _hyposea(name: str, center_m: Vec3) -> Part:
    return Part(
        name,
        HYPOSEA_V2_MASS_KG,
        Shape.CYLINDER,
        (HYPOSEA_RADIUS_M, HYPOSEA_DEPTH_M),
        center_m,
        Axis.Y,
        ACTUATOR_RGBA,
    )


def _joint(
    name: str,
    origin_m: Vec3,
    range_rad: tuple[float, float],
    sea: HypoSeaParams,
    reflect_rotor: bool,
) -> JointSpec:
    # A rigid SEA moves its rotor N times faster than the joint: J_r N^2 and b_r N^2 at the joint.
    n2 = sea.gear_ratio**2
    return JointSpec(
        name,
        origin_m,
        range_rad,
        armature_kgm2=sea.j_rotor_kgm2 * n2 if reflect_rotor else 0.0,
        damping_nms=sea.b_rotor_nms * n2 if reflect_rotor else 0.0,
        torque_limit_nm=JOINT_TORQUE_LIMIT_NM,
    )


def jimi_description(
    variant: Variant = Variant.MINIMAL,
    sea: HypoSeaParams | None = None,
    *,
    reflect_rotor: bool = True,
) -> JimiDescription:
    """Build JIMI's description.

    ``reflect_rotor`` models each SEA as rigid (rotor inertia and friction reflected to the
    joint as armature and damping); turn it off when the rotors get their own degrees of freedom.
    """
    sea = HypoSeaParams() if sea is None else sea
    y = LEG_LATERAL_M
    shell_center_z = BODY_LENGTH_M / 2.0 - HIP_ABOVE_BODY_END_M
    body_parts = [
        Part(
            "body_shell",
            BODY_CFRP_MASS_KG,
            Shape.BOX,
            (0.12, 0.10, BODY_LENGTH_M),
            (0.0, 0.0, shell_center_z),
        ),
        # Coaxial with the hip, housing on the body: the hip torque acts body -> thigh.
        # y = -0.11: outside the shell's -y face (shell 10 cm deep, 1.5 cm clearance).
        _hyposea("hip_actuator", (0.0, -0.11, 0.0)),
    ]
    thigh_parts = (
        Part(
            "thigh_beam",
            THIGH_CFRP_MASS_KG,
            Shape.BOX,
            (0.05, 0.04, THIGH_LENGTH_M),
            (0.0, y, -THIGH_LENGTH_M / 2.0),
        ),
        # Coaxial with the hip but fixed to the thigh, driving the knee 1:1 along the thigh:
        # the knee torque acts thigh -> shank (the seed's D_j) and adds no leg swing inertia
        # beyond the housing's own.
        # y = 0.17: outside the thigh beam's +y face (beam 4 cm deep, 1.5 cm clearance).
        _hyposea("knee_actuator", (0.0, 0.17, 0.0)),
    )
    shank_parts = (
        Part(
            "shank_tube",
            SHANK_CFRP_MASS_KG,
            Shape.CYLINDER,
            (0.015, SHANK_LENGTH_M),
            (0.0, y, -SHANK_LENGTH_M / 2.0),
        ),
    )
    listed = math.fsum(
        (BODY_CFRP_MASS_KG, THIGH_CFRP_MASS_KG, SHANK_CFRP_MASS_KG, 2 * HYPOSEA_V2_MASS_KG)
    )
    # Motor boards, wiring, IMU and fasteners: inside the shell just above the hip, next to
    # the actuators they drive (short phase wires).
    body_parts.append(
        Part(
            "electronics",
            MINIMAL_MASS_KG - listed,
            Shape.BOX,
            (0.10, 0.08, 0.12),
            (0.0, 0.0, 0.12),
            rgba=ELECTRONICS_RGBA,
        )
    )
    name = "jimi"
    if variant is Variant.AUTONOMOUS:
        # Battery and computer high in the shell: a larger body pitch inertia slows the
        # pitch disturbances the horizontal GRF causes.
        body_parts.append(
            Part(
                "battery_computer",
                AUTONOMOUS_MASS_KG - MINIMAL_MASS_KG,
                Shape.BOX,
                (0.10, 0.08, 0.16),
                (0.0, 0.0, 0.30),
                rgba=BATTERY_RGBA,
            )
        )
        name = "jimi_autonomous"
    return JimiDescription(
        name=name,
        body=Link("body", tuple(body_parts)),
        thigh=Link("thigh", thigh_parts),
        shank=Link("shank", shank_parts),
        hip=_joint("hip", (0.0, 0.0, 0.0), (-1.6, 1.6), sea, reflect_rotor),
        knee=_joint("knee", (0.0, 0.0, -THIGH_LENGTH_M), (0.0, 2.6), sea, reflect_rotor),
    )


@dataclass(frozen=True, slots=True)
class StandingPose:
    """Upright body, foot right under the hip, sole touching the ground plane z = 0."""

    hip_rad: float
    """Hip angle."""
    knee_rad: float
    """Knee angle."""
    hip_height_m: float
    """Height of the hip axis above the ground."""


def standing_pose(desc: JimiDescription, knee_rad: float = HOME_KNEE_RAD) -> StandingPose:
    """The pose of the ``home`` keyframe for a given knee bend.

    Foot x relative to the hip is -l1 sin(h) - l2 sin(h + k); zero when
    tan(h) = -l2 sin(k) / (l1 + l2 cos(k)).
    """
    lo, hi = desc.knee.range_rad
    if not lo <= knee_rad <= hi:
        raise RobotModelError(f"knee_rad must lie in the knee range {lo, hi}, got {knee_rad!r}")
    l1, l2 = desc.thigh_length_m, desc.shank_length_m
    hip = math.atan2(-l2 * math.sin(knee_rad), l1 + l2 * math.cos(knee_rad))
    depth = l1 * math.cos(hip) + l2 * math.cos(hip + knee_rad)
    return StandingPose(hip, knee_rad, depth + desc.foot_radius_m)
