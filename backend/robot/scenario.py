"""How JIMI is mounted: free in the plane, on a pitch-locking boom, or clamped on a test stand.

The mount decides which base joints exist. Generalized coordinates are, in this order and
identical in MuJoCo (qpos/qvel) and pinocchio (q/v):

======== ============ ========================================================
mount    coordinates  meaning
======== ============ ========================================================
FREE     x, z, pitch  world position of the hip axis, body pitch about +y
BOOM     x, z         as FREE, pitch held at zero
STAND    (none)       body clamped upright, hip axis at ``stand_hip_height_m``
all      hip, knee    joint angles (see ``backend.robot.description``)
======== ============ ========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from backend.robot.description import JimiDescription, standing_pose
from backend.robot.errors import RobotModelError

#: Base joint names, in chain order (MuJoCo joints and pinocchio joints alike).
BASE_X = "base_x"
BASE_Z = "base_z"
BASE_PITCH = "base_pitch"
#: Actuated joint names, in chain order.
ACTUATED_JOINTS = ("hip", "knee")
#: Top surface of the stand's force plate above the floor.
FORCE_PLATE_TOP_M = 0.02
#: Knee bends at which the foot may meet the force plate [rad]: from 0.2 rad, away from the
#: straight leg (singular: no vertical force control), to 2.2 rad, 0.4 rad short of the
#: knee's stop, where thigh and shank still clear the plate.
STAND_KNEE_RANGE_RAD = (0.2, 2.2)


class Mount(StrEnum):
    """Which base joints the robot has."""

    FREE = "free"
    """Planar floating base: slide x, slide z, hinge pitch (MuJoCo has no planar joint)."""
    BOOM = "boom"
    """Slide x and z only: a long boom keeps the body upright."""
    STAND = "stand"
    """No base joint: the body is clamped to a test stand, the foot on a force plate."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """A mount and its settings."""

    mount: Mount = Mount.FREE
    """Which base joints exist."""
    stand_hip_height_m: float | None = None
    """STAND only: hip axis height above the floor; None puts the foot of the ``home`` pose
    just on the force plate."""

    def __post_init__(self) -> None:
        h = self.stand_hip_height_m
        if h is not None and self.mount is not Mount.STAND:
            raise RobotModelError("stand_hip_height_m is only allowed with Mount.STAND")
        if h is not None and not (math.isfinite(h) and 0.0 < h < 2.0):
            raise RobotModelError(f"stand_hip_height_m must lie in (0, 2) m, got {h!r}")

    @property
    def base_joints(self) -> tuple[str, ...]:
        """Names of the base joints, in chain order."""
        if self.mount is Mount.FREE:
            return (BASE_X, BASE_Z, BASE_PITCH)
        if self.mount is Mount.BOOM:
            return (BASE_X, BASE_Z)
        return ()

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Every generalized coordinate, in q/v order."""
        return self.base_joints + ACTUATED_JOINTS

    def model_name(self, desc: JimiDescription) -> str:
        """File and model name: ``jimi``, ``boom``, ``stand``; variants keep their suffix."""
        suffix = desc.name.removeprefix("jimi")
        return ("jimi" if self.mount is Mount.FREE else self.mount.value) + suffix

    def clamp_height_m(self, desc: JimiDescription) -> float:
        """STAND: the hip axis height the body is clamped at."""
        if self.stand_hip_height_m is not None:
            return self.stand_hip_height_m
        return FORCE_PLATE_TOP_M + standing_pose(desc).hip_height_m

    def home_q(self, desc: JimiDescription) -> tuple[float, ...]:
        """q of the ``home`` keyframe: upright body, foot under the hip, sole on the ground.

        On the stand the clamp height decides where the foot is; by default on the plate.
        """
        pose = standing_pose(desc)
        base = {BASE_X: 0.0, BASE_Z: pose.hip_height_m, BASE_PITCH: 0.0}
        return (*(base[j] for j in self.base_joints), pose.hip_rad, pose.knee_rad)


def stand_knee_rad(desc: JimiDescription, hip_height_m: float) -> float:
    """The knee bend that puts the sole on the force plate, foot under the hip, with the hip
    axis clamped at ``hip_height_m``; RobotModelError if the leg cannot reach the plate there.

    Hip to foot centre is d = h - plate top - foot radius = sqrt(l1^2 + l2^2 + 2 l1 l2 cos k).
    """
    l1, l2 = desc.thigh_length_m, desc.shank_length_m
    depth = hip_height_m - FORCE_PLATE_TOP_M - desc.foot_radius_m
    cos_knee = (depth * depth - l1 * l1 - l2 * l2) / (2.0 * l1 * l2) if depth > 0 else -2.0
    knee = math.acos(cos_knee) if -1.0 <= cos_knee <= 1.0 else math.nan
    lo, hi = STAND_KNEE_RANGE_RAD
    if not (math.isfinite(hip_height_m) and lo <= knee <= hi):
        low, high = stand_height_range_m(desc)
        raise RobotModelError(
            f"a stand height of {hip_height_m!r} m is out of the leg's reach: the foot stands "
            f"on the force plate for hip heights from {low:.3f} to {high:.3f} m "
            f"(knee bent {lo} to {hi} rad)"
        )
    return knee


def stand_height_range_m(desc: JimiDescription) -> tuple[float, float]:
    """(lowest, highest) hip axis height at which the foot reaches the force plate [m]."""
    l1, l2 = desc.thigh_length_m, desc.shank_length_m
    base = FORCE_PLATE_TOP_M + desc.foot_radius_m

    def height(knee: float) -> float:
        return base + math.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * math.cos(knee))

    lo, hi = STAND_KNEE_RANGE_RAD
    # Round inwards to the micrometre, so that both ends are accepted themselves.
    return math.ceil(height(hi) * 1e6) / 1e6, math.floor(height(lo) * 1e6) / 1e6
