"""Values that flow through the balance controller: sensor samples in, the robot's state out."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from backend.robot.dynamics import FloatArray


@dataclass(frozen=True, slots=True)
class JointSample:
    """What one HypoSEA board reports about its joint (decoded telemetry, SI units)."""

    t_s: float
    """Board timestamp."""
    link_rad: float
    """Link (joint) angle from the link encoder."""
    deflection_rad: float
    """Spring deflection q_r / N - q_l."""
    rotor_rad: float
    """Rotor (motor shaft) angle."""


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One motion-capture frame of the body: the hip axis in the world x-z plane and pitch."""

    t_capture_s: float
    """When the cameras saw it, on the boards' clock (it arrives later)."""
    x_m: float
    z_m: float
    pitch_rad: float
    """About +y (positive tilts the top of the body forward)."""


class Phase(StrEnum):
    """Where in the hop the controller is."""

    STAND = "stand"
    """Holding the start pose before the first push."""
    STANCE = "stance"
    """Foot on the ground: shaping the ground reaction force."""
    FLIGHT = "flight"
    """Foot in the air: swinging the leg to its touchdown place."""
    FALLEN = "fallen"
    """Gave up: the state left the range the controller can handle."""


@dataclass(frozen=True, slots=True)
class RobotState:
    """The estimated state of the robot at one instant (never the simulator's truth)."""

    t_s: float
    q: FloatArray
    """Generalized coordinates in the model's order (``Scenario.coordinate_names``)."""
    v: FloatArray
    """Generalized velocities."""
    com_xz: tuple[float, float]
    """Centre of mass, world x and z."""
    com_v_xz: tuple[float, float]
    """Velocity of the centre of mass."""
    foot_xz: tuple[float, float]
    """Foot centre, world x and z."""
    foot_v_xz: tuple[float, float]
    """Velocity of the foot centre."""
    angular_momentum_nms: float
    """Centroidal angular momentum about +y."""
